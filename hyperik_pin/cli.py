"""The ``hyperik`` command: run scenarios, build snake URDFs, plot saved runs.

::

    hyperik run CONFIG [--method NAME] [--qp-backend NAME] [--out DIR] [--json] [--quiet]
                       [--max-steps N] [--live] [--replay PATH]
    hyperik build-urdf --joints N [--plane xz|3d] [--link-length L | --link-lengths L1 ...]
                       [--radius R] [--limit L | --limits L1 ...] [--base-rpy R P Y]
                       [--name NAME] -o PATH
    hyperik plot RUN.npz [-o DIR]
    hyperik replay RUN.npz [-o OUT.html] [--config CONFIG] [--fps FPS] [--no-critical-points]
    hyperik methods

Exit status: 0 on success, 2 for a bad config or bad arguments (nothing is written), 1 when
a run that started fails, 130 on Ctrl-C and 143 on SIGTERM (a run's files: all or none).
Results go to stdout, messages and the progress bar to stderr.
Heavy modules (Pinocchio, matplotlib) are imported inside the subcommands.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from .atomic import write_text_atomic
from .exceptions import ConfigError, HyperIKError

if TYPE_CHECKING:
    from .scenario import Scenario
    from .simulation import RunResult
    from .viz import ReplayFile

logger = logging.getLogger("hyperik_pin.cli")

PROG = "hyperik"

#: Files written by ``hyperik run --out DIR`` (besides the three plots).
RUN_FILE = "run.npz"
SUMMARY_FILE = "summary.json"
SNAPSHOTS_FILE = "snapshots.png"
REPLAY_FILE = "replay.html"


# --------------------------------------------------------------------------- helpers
def _number(text: str) -> float:
    """A finite number, or an expression in ``pi`` such as ``pi/3`` (argparse type)."""
    from .config import Reader

    try:
        return Reader("<command line>", {}).number(text, "value")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(exc.reason) from None


def _limit(text: str) -> float | None:
    """A joint limit L [rad] meaning [-L, L], or ``none`` for an unlimited joint."""
    if text.strip().lower() in ("none", "null", "inf"):
        return None
    return _number(text)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _write_text_atomic(text: str, path: Path) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_text_atomic(text, path)


def _json_ready(value: Any) -> Any:
    """``value`` with non-finite floats replaced by ``None`` (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@contextlib.contextmanager
def _staged(out: Path) -> Iterator[Path]:
    """A staging folder inside ``out`` for a run's files: on success each is moved into
    ``out`` (``os.replace``, one rename a file) and the folder removed; on any error or
    interruption (Ctrl-C, SIGTERM: :func:`main` turns it into SystemExit) the folder is
    removed, and ``out`` too if this call created it and it is empty. A run's outputs
    are then never a partial set of new files (only old ones a new run did not reach)."""
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(dir=out, prefix=".staging-"))
    except OSError as exc:
        raise HyperIKError(f"--out {out}: cannot write there: {exc}") from None
    try:
        yield stage
        with _signals_held():  # the moves, a few renames, are not cut in the middle
            for path in sorted(stage.iterdir()):
                os.replace(path, out / path.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if created and not any(out.iterdir()):
            out.rmdir()


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM held back (delivered on exit) where the platform can."""
    held = {signal.SIGINT, signal.SIGTERM}
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise HyperIKError(f"--out {out}: exists and is not a directory")
    existing = next(p for p in (out.absolute(), *out.absolute().parents) if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise HyperIKError(f"--out {out}: cannot write into {existing}")


@contextlib.contextmanager
def _progress_bar(enabled: bool, description: str) -> Iterator[Callable[[int, int], None] | None]:
    """A ``progress(step, total)`` callback drawing a tqdm bar on stderr, or None.

    The bar shows only for runs longer than two seconds (tqdm's ``delay``); without tqdm
    there is no bar.
    """
    if not enabled:
        yield None
        return
    try:
        from tqdm import tqdm
    except ImportError:
        logger.debug("tqdm is not installed: no progress bar (pip install tqdm)")
        yield None
        return
    bar = tqdm(total=None, desc=description, unit="step", file=sys.stderr, delay=2.0,
               dynamic_ncols=True, leave=False)
    done = 0

    def progress(step: int, total: int) -> None:
        nonlocal done
        if bar.total != total:
            bar.total = total
        bar.update(step - done)
        done = step

    try:
        yield progress
    finally:
        bar.close()


def _format_table(summary: dict[str, Any], result: RunResult) -> str:
    """The figures of a run as a human-readable table."""
    rows: list[tuple[str, str]] = [
        ("scenario", str(summary["scenario"])),
        ("method", str(summary["method"])),
        ("steps", f"{summary['steps']}  ({summary.get('duration_s', 0.0):.2f} s simulated)"),
        ("dt [s]", f"{summary['dt']:g}"),
        ("EE error max [m]", f"{summary['ee_error_max_m']:.4g}"
         + (f"  (t = {summary['ee_error_max_time_s']:.2f} s)" if "ee_error_max_time_s" in summary
            else "")),
        ("EE error final [m]", f"{summary['ee_error_final_m']:.4g}"),
        ("EE error RMS [m]", f"{summary['ee_error_rms_m']:.4g}"),
        ("joint limit violation max [rad]", f"{summary['joint_limit_violation_max_rad']:.4g}"),
    ]
    tail: list[tuple[str, str]] = []
    if summary.get("clearance_infeasible_steps"):
        tail.append(("clearance-infeasible steps", str(summary["clearance_infeasible_steps"])))
    for level, count in summary.get("infeasible_steps_per_level", {}).items():
        if count:
            tail.append((f"infeasible steps, level {level}", str(count)))
    tail += [
        ("step time median [us]", f"{summary['step_time_median_us']:.1f}"),
        ("step time p99 [us]", f"{summary['step_time_p99_us']:.1f}"),
        ("wall time [s]", f"{summary['wall_time_s']:.2f}"),
    ]
    width = max(len(k) for k, _ in rows + tail)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    names = list(summary["clearance_min_m"])
    if names:
        name_width = max(len("obstacle"), *(len(n) for n in names))
        lines.append("")
        lines.append(f"{'obstacle':<{name_width}}  {'min clearance [m]':>17}  {'d_m [m]':>7}  "
                     f"{'steps < d_m':>11}")
        for k, name in enumerate(names):
            lines.append(f"{name:<{name_width}}  {summary['clearance_min_m'][name]:>17.4g}  "
                         f"{float(result.critical_distance[k]):>7.3g}  "
                         f"{summary['below_critical_steps'][name]:>11d}")
        lines.append("")
    lines += [f"{k:<{width}}  {v}" for k, v in tail]
    return "\n".join(lines)


def _check_replay_path(path: Path) -> None:
    if path.is_dir():
        raise HyperIKError(f"--replay {path}: is a directory (give the HTML file to write)")
    if path.parent.exists() and not path.parent.is_dir():
        raise HyperIKError(f"--replay {path}: {path.parent} is not a directory")


def _size(n_bytes: int) -> str:
    return f"{n_bytes / 1e6:.2f} MB" if n_bytes >= 1e5 else f"{n_bytes / 1e3:.1f} kB"


@contextlib.contextmanager
def _live_viewer(enabled: bool, scenario: Any) -> Iterator[Any]:
    """A :class:`~hyperik_pin.viz.LiveViewer` (its URL on stderr), stopped on exit; or None."""
    if not enabled:
        yield None
        return
    from .viz import LiveViewer

    live = LiveViewer(scenario)
    try:
        print(f"{PROG}: live view at {live.url} (meshcat, localhost only)", file=sys.stderr)
        yield live
    finally:
        live.close()


def _finish_live(live: Any, result: RunResult) -> None:
    """Stream the run to the live view, then wait for Enter when run from a terminal."""
    frames = live.play(result)
    logger.info("streamed %d frames to %s", frames, live.url)
    if sys.stdin.isatty() and sys.stderr.isatty():
        print(f"{PROG}: the run is loaded as an animation (Open Controls > Animations); "
              "press Enter to stop the meshcat server", file=sys.stderr)
        with contextlib.suppress(EOFError):
            input()


# ------------------------------------------------------------------------ subcommands
def _cmd_run(args: argparse.Namespace, stdout: TextIO) -> int:
    from .plots import require_matplotlib, save_thesis_plots
    from .scenario import load_scenario
    from .simulation import run_scenario
    from .solvers import available_solvers

    # Everything that can be refused is checked before anything is written or run.
    if args.method is not None and args.method not in available_solvers():
        from .exceptions import UnknownSolverError

        raise UnknownSolverError(args.method, available_solvers())
    out: Path | None = args.out
    replay: Path | None = args.replay
    if out is not None:
        _check_out_dir(out)
        require_matplotlib()
    if replay is not None:
        _check_replay_path(replay)
    if out is not None or replay is not None or args.live:
        from .viz import require_meshcat

        require_meshcat()
    scenario = load_scenario(args.config)
    overrides: dict[str, Any] = {}
    if args.qp_backend is not None:
        overrides["qp_backend"] = args.qp_backend
    controller = scenario.controller(args.method, **overrides)  # validates method and backend
    method = controller.method

    show_bar = not (args.quiet or args.json) and sys.stderr.isatty()
    with _live_viewer(args.live, scenario) as live:
        try:
            with _progress_bar(show_bar, f"{scenario.name}/{method}") as progress:
                result = run_scenario(scenario, args.method, progress=progress,
                                      max_steps=args.max_steps, **overrides)
        except HyperIKError as exc:
            print(f"{PROG}: run failed: {exc}", file=sys.stderr)
            return 1
        if live is not None:
            _finish_live(live, result)
    summary = result.summary()

    written: list[Path] = []
    replays: list[ReplayFile] = []
    if out is not None:
        from .snapshots import save_snapshots
        from .viz import write_replay

        with _staged(out) as stage:  # the whole set of files, or none of it
            staged = [result.save(stage / RUN_FILE)]
            staged += save_thesis_plots(result, stage)
            staged.append(save_snapshots(scenario, result, stage / SNAPSHOTS_FILE))
            staged_replay = write_replay(scenario, result, stage / REPLAY_FILE)
            staged.append(staged_replay.path)
            _write_text_atomic(json.dumps(_json_ready(summary), indent=2, allow_nan=False)
                               + "\n", stage / SUMMARY_FILE)
            staged.append(stage / SUMMARY_FILE)
        written = [out / path.name for path in staged]
        replays.append(staged_replay._replace(path=out / REPLAY_FILE))
    if replay is not None:
        from .viz import write_replay

        replays.append(write_replay(scenario, result, replay))
    for path in written + [r.path for r in replays if r.path not in written]:
        logger.info("wrote %s", path)
    for r in replays:
        logger.info("%s: %s, %d frames at %g fps", r.path, _size(r.size_bytes), r.frames, r.fps)

    if args.json:
        stdout.write(json.dumps(_json_ready(summary), allow_nan=False) + "\n")
    else:
        stdout.write(_format_table(summary, result) + "\n")
        if written:
            stdout.write(f"\nwrote {', '.join(p.name for p in written)} to {out}\n")
        if replay is not None:
            r = replays[-1]
            stdout.write(f"wrote {r.path} ({_size(r.size_bytes)}, {r.frames} frames at "
                         f"{r.fps:g} fps)\n")
    return 0


def _cmd_build_urdf(args: argparse.Namespace, stdout: TextIO) -> int:
    from .urdf import SnakeSpec, render_snake_urdf, write_urdf

    n: int = args.joints
    lengths = tuple(args.link_lengths) if args.link_lengths is not None else (args.link_length,) * n
    if args.limits is not None:
        limits = tuple(args.limits)
    else:
        limits = (args.limit,) * n
    options: dict[str, Any] = {}
    if args.base_rpy is not None:
        options["base_rpy"] = tuple(args.base_rpy)
    spec = SnakeSpec(joints=n, plane=args.plane, link_lengths=lengths, link_radius=args.radius,
                     limits=limits, name=args.name, **options)
    write_urdf(render_snake_urdf(spec), args.output)
    logger.info("wrote %s", args.output)
    if not args.quiet:
        stdout.write(f"wrote {args.output} ({spec.joints} joints, {spec.plane}, "
                     f"{spec.total_length:g} m)\n")
    return 0


def _read_run(path: Path) -> dict[str, Any]:
    """A saved run.npz; an unreadable file is a HyperIKError naming it."""
    from .simulation import load_run

    try:
        return load_run(path)
    except (OSError, ValueError) as exc:
        raise HyperIKError(f"{path}: cannot read the run file: {exc}") from None


def _cmd_plot(args: argparse.Namespace, stdout: TextIO) -> int:
    from .plots import require_matplotlib, save_thesis_plots
    from .snapshots import save_snapshots

    require_matplotlib()
    path: Path = args.run
    run = _read_run(path)
    out: Path = args.output if args.output is not None else path.parent
    _check_out_dir(out)
    scenario = _plot_scenario(args, run)
    with _staged(out) as stage:  # every file, or none of them
        staged = save_thesis_plots(run, stage)
        if scenario is not None:
            staged.append(save_snapshots(scenario, run, stage / SNAPSHOTS_FILE))
    if not args.quiet:
        for p in staged:
            stdout.write(f"wrote {out / p.name}\n")
        if scenario is None:
            print(f"{PROG}: {SNAPSHOTS_FILE} not written: {path} does not record a scenario "
                  f"file that exists; pass --config CONFIG", file=sys.stderr)
    return 0


def _plot_scenario(args: argparse.Namespace, run: dict[str, Any]) -> Scenario | None:
    """The scenario of ``plot``'s snapshots: ``--config`` (a file that does not load is an
    error), else the one the run file records if that file still exists, else None."""
    from .scenario import load_scenario

    if args.config is not None:
        return load_scenario(args.config)
    recorded = _recorded_scenario(run)
    return load_scenario(recorded) if recorded is not None and recorded.is_file() else None


def _recorded_scenario(run: dict[str, Any]) -> Path | None:
    """The scenario file a run file records, or None."""
    recorded = str(run["scenario_path"].item()) if "scenario_path" in run else ""
    return Path(recorded) if recorded else None


def _replay_scenario(args: argparse.Namespace, run: dict[str, Any]) -> Path:
    """The scenario file of a replay: --config, else the one the run file records."""
    if args.config is not None:
        config: Path = args.config
        return config
    recorded = _recorded_scenario(run)
    if recorded is None:
        raise HyperIKError(f"{args.run}: the run file does not record its scenario file; "
                           "pass --config CONFIG")
    return recorded


def _cmd_replay(args: argparse.Namespace, stdout: TextIO) -> int:
    from .scenario import load_scenario
    from .viz import require_meshcat, write_replay

    require_meshcat()
    path: Path = args.run
    run = _read_run(path)
    output: Path = args.output if args.output is not None else path.parent / REPLAY_FILE
    _check_replay_path(output)
    scenario = load_scenario(_replay_scenario(args, run))
    replay = write_replay(scenario, run, output, fps=args.fps,
                          critical_points=not args.no_critical_points)
    logger.info("wrote %s", replay.path)
    if not args.quiet:
        stdout.write(f"wrote {replay.path} ({_size(replay.size_bytes)}, {replay.frames} frames "
                     f"at {replay.fps:g} fps)\n")
    return 0


def _positive_number(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _cmd_methods(args: argparse.Namespace, stdout: TextIO) -> int:
    from .solvers import available_solvers

    for name in available_solvers():
        stdout.write(name + "\n")
    return 0


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hyperik`` (no heavy imports)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="log INFO (-vv: DEBUG) messages on stderr")
    parser = argparse.ArgumentParser(
        prog=PROG, description="Strict-priority IK for snake robots: run scenarios, build "
        "URDFs, plot runs.")
    # Its own action: the subcommands share ``common``'s, whose default must stay SUPPRESS
    # so that "hyperik -v run ..." is not reset by the subparser.
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="log INFO (-vv: DEBUG) messages on stderr")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", parents=[common], help="run a scenario and print its figures",
                         description="Run a scenario (YAML) in closed loop and print its figures.")
    run.add_argument("config", type=Path, metavar="CONFIG", help="scenario file (YAML)")
    run.add_argument("--method", metavar="NAME",
                     help="solver (default: the scenario's; see 'hyperik methods')")
    run.add_argument("--qp-backend", metavar="NAME", help="QP backend of the hqp solver")
    run.add_argument("--out", type=Path, metavar="DIR",
                     help=f"write {RUN_FILE}, the three plots and {SNAPSHOTS_FILE} (PNG), "
                     f"{REPLAY_FILE} and {SUMMARY_FILE} into DIR")
    run.add_argument("--json", action="store_true",
                     help="print exactly one JSON object (the figures) on stdout")
    run.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    run.add_argument("--max-steps", type=_positive_int, metavar="N",
                     help="stop after N control ticks (short runs)")
    run.add_argument("--live", action="store_true",
                     help="show the run in a meshcat server on 127.0.0.1 (URL on stderr); "
                     "the server stops at the end")
    run.add_argument("--replay", type=Path, metavar="PATH",
                     help="write the run as a self-contained HTML replay (offline, no server)")
    run.set_defaults(handler=_cmd_run)

    urdf = sub.add_parser("build-urdf", parents=[common], help="render a snake URDF from the xacro",
                          description="Render an N-joint snake from xacro/snake.urdf.xacro.")
    urdf.add_argument("--joints", type=_positive_int, required=True, metavar="N",
                      help="number of joints (and links)")
    urdf.add_argument("--plane", choices=("xz", "3d"), default="xz",
                      help="xz: planar (joints about -y); 3d: pitch and yaw alternating")
    lengths = urdf.add_mutually_exclusive_group()
    lengths.add_argument("--link-length", type=_number, default=0.5, metavar="L",
                         help="length of every link [m] (default 0.5)")
    lengths.add_argument("--link-lengths", type=_number, nargs="+", metavar="L",
                         help="length of each link [m], N values")
    urdf.add_argument("--radius", type=_number, default=0.01, metavar="R",
                      help="link radius [m] (default 0.01)")
    limits = urdf.add_mutually_exclusive_group()
    limits.add_argument("--limit", type=_limit, default=None, metavar="L",
                        help="every joint within [-L, L] [rad] (default: none, unlimited)")
    limits.add_argument("--limits", type=_limit, nargs="+", metavar="L",
                        help="per-joint limit [rad] or 'none', N values")
    urdf.add_argument("--base-rpy", type=_number, nargs=3, metavar=("R", "P", "Y"),
                      help="fixed base rotation, roll pitch yaw [rad]")
    urdf.add_argument("--name", default="snake", help="robot name (default: snake)")
    urdf.add_argument("-o", "--output", type=Path, required=True, metavar="PATH",
                      help="URDF file to write")
    urdf.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    urdf.set_defaults(handler=_cmd_build_urdf)

    plot = sub.add_parser("plot", parents=[common], help="the thesis plots of a saved run",
                          description="Write ee_error.png, joint_angles.png and clearance.png "
                          "from a run file, and snapshots.png when its scenario file is found.")
    plot.add_argument("run", type=Path, metavar="RUN.npz", help="run file of 'hyperik run --out'")
    plot.add_argument("-o", "--output", type=Path, metavar="DIR",
                      help="output folder (default: the run file's folder)")
    plot.add_argument("--config", type=Path, metavar="CONFIG",
                      help=f"scenario file of the run, for {SNAPSHOTS_FILE} (default: the one "
                      "the run file records, if it exists)")
    plot.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    plot.set_defaults(handler=_cmd_plot)

    replay = sub.add_parser("replay", parents=[common], help="an offline HTML replay of a saved run",
                            description="Write a self-contained HTML page (meshcat, no server) "
                            "that plays a saved run.")
    replay.add_argument("run", type=Path, metavar="RUN.npz", help="run file of 'hyperik run --out'")
    replay.add_argument("-o", "--output", type=Path, metavar="OUT.html",
                        help=f"HTML file to write (default: {REPLAY_FILE} next to the run file)")
    replay.add_argument("--config", type=Path, metavar="CONFIG",
                        help="scenario file of the run (default: the one the run file records)")
    replay.add_argument("--fps", type=_positive_number, default=25.0,
                        help="frames per simulated second (default 25)")
    replay.add_argument("--no-critical-points", action="store_true",
                        help="do not draw the critical pairs of active obstacles")
    replay.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    replay.set_defaults(handler=_cmd_replay)

    methods = sub.add_parser("methods", parents=[common], help="list the registered solvers")
    methods.set_defaults(handler=_cmd_methods)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hyperik``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)  # exits 2 on bad arguments
    level = logging.WARNING if args.verbose == 0 else logging.INFO if args.verbose == 1 else logging.DEBUG
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    handler: Callable[[argparse.Namespace, TextIO], int] = args.handler
    # SIGTERM as SystemExit, so that interrupted writes clean up (their finally blocks run)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    _TERMINATED.clear()
    try:
        return handler(args, sys.stdout)
    except BaseException as exc:
        if _TERMINATED:  # whatever the SystemExit became on its way out (numpy's zip
            # writer replaces it with its own error): the status of a terminated process
            _release_quietly(exc)
            print(f"{PROG}: terminated", file=sys.stderr)
            return 128 + _TERMINATED[0]
        if isinstance(exc, HyperIKError):
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, KeyboardInterrupt):
            print(f"{PROG}: interrupted", file=sys.stderr)
            return 130
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


#: The signal :func:`_terminate` received during :func:`main`, if any.
_TERMINATED: list[int] = []


def _release_quietly(exc: BaseException) -> None:
    """Free, now, what the signal cut off half-built, with its complaints in the log.

    A zip writer interrupted inside its constructor complains from its ``__del__`` when it
    is collected (``'ZipFile' object has no attribute '_writing'``, printed as an ignored
    exception with a traceback after the exit message). Such objects are held by the
    tracebacks of ``exc`` and of the exceptions it chains: those are dropped and the
    garbage collected while ignored exceptions go to the log at DEBUG."""
    def log(unraisable: Any) -> None:
        logger.debug("while terminating, ignored in %r: %r", unraisable.object,
                     unraisable.exc_value)

    previous = sys.unraisablehook
    sys.unraisablehook = log
    try:
        pending: list[BaseException | None] = [exc]
        seen: set[int] = set()
        while pending:
            e = pending.pop()
            if e is None or id(e) in seen:
                continue
            seen.add(id(e))
            e.__traceback__ = None
            pending += [e.__context__, e.__cause__]
        gc.collect()
    finally:
        sys.unraisablehook = previous


def _terminate(signum: int, frame: Any) -> None:
    """SIGTERM's handler in :func:`main`: unwind through SystemExit (so that the writes'
    cleanup runs), and :func:`main` exits with 128 + the signal's number, as the default
    action's status reads in a shell."""
    _TERMINATED.append(signum)
    raise SystemExit(128 + signum)


if __name__ == "__main__":
    raise SystemExit(main())

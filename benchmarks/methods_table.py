"""The README's table of methods x scenarios, produced by the CLI.

    python benchmarks/methods_table.py [--methods exact successive hqp] [--configs ...]

Runs ``hyperik run CONFIG --method M --json`` for every pair and prints a Markdown table
(max / final / RMS tip error, max joint-limit violation, minimum clearance per obstacle,
steps declared infeasible, steps the step check scaled, median step time).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(config: str, method: str) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "hyperik_pin.cli", "run", config, "--method", method,
                          "--json"], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=["exact", "successive", "hqp"])
    parser.add_argument("--configs", nargs="+",
                        default=["configs/torus13.yaml", "configs/prototype5.yaml"])
    parser.add_argument("--json", action="store_true", help="print the raw summaries")
    args = parser.parse_args(argv)
    rows = [run(c, m) for c in args.configs for m in args.methods]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| scenario | method | max error [mm] | final error [mm] | RMS error [mm] "
          "| limit violation [rad] | min clearance per obstacle [m] | infeasible steps "
          "| scaled steps | median step [µs] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        clear = ", ".join(f"{k} {v:.3f}" for k, v in r["clearance_min_m"].items())  # type: ignore[union-attr]
        infeasible = r["infeasible_steps_per_level"].get("obstacles", 0)  # type: ignore[union-attr]
        print(f"| {r['scenario']} | {r['method']} | {1e3 * r['ee_error_max_m']:.3f} "  # type: ignore[operator]
              f"| {1e3 * r['ee_error_final_m']:.4f} | {1e3 * r['ee_error_rms_m']:.3f} "  # type: ignore[operator]
              f"| {r['joint_limit_violation_max_rad']:.1e} | {clear} | {infeasible} "
              f"| {r['scaled_steps']} | {r['step_time_median_us']:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""QP backends of the hierarchical QP: native proxsuite, or any qpsolvers backend by name.

Every backend solves the same dense problem

.. math::

    \\min_x \\tfrac12 x^\\top H x + g^\\top x
    \\quad \\text{s.t.} \\quad l \\le C x \\le u ,

with :math:`H \\succeq 0` (positive *semi*-definite: the levels of ``hqp`` are rarely
strictly convex), ``-inf``/``inf`` allowed in ``l``/``u``, and no equality block (``hqp``
eliminates equalities by a null-space parametrisation before it calls a backend).

Problems are addressed by *slot*: one slot per position in the cascade of ``hqp``, so that
a backend can keep one workspace per level and warm-start it from the previous tick.

* ``proxsuite`` (default): :class:`ProxsuiteBackend`, one ``proxsuite.proxqp.dense.QP``
  per slot, reused (``update`` + warm start) while the sizes ``(n_var, n_eq, n_in)`` do
  not change (rows are padded to a multiple of 8 so that a few more or fewer rows keep
  the workspace), re-initialised when they do. A warm solve that does not report success
  is retried cold, so a spurious status of a warm start never reaches the caller.
* any name of ``qpsolvers.available_solvers`` (``daqp``, ``proxqp``, ``quadprog``,
  ``osqp``, ...): :class:`QpsolversBackend`, through ``qpsolvers.solve_problem``.

Failures of a backend (a status other than solved, or an exception raised by the
third-party package) come back as ``QPResult(solved=False, message=...)``, never as a
third-party exception.
"""

from __future__ import annotations

import abc
import importlib.util
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..exceptions import BackendNotInstalledError, SolverError, UnknownBackendError
from ..stack import FloatArray

logger = logging.getLogger(__name__)

#: Name of the native proxsuite backend (dense ProxQP, warm-started per level).
PROXSUITE = "proxsuite"

#: Every backend name qpsolvers 4.x knows, with the line that installs it.
QPSOLVERS_INSTALL_LINES: Mapping[str, str] = {
    "clarabel": "pip install clarabel",
    "copt": "pip install coptpy",
    "cvxopt": "pip install cvxopt",
    "daqp": "pip install daqp",
    "ecos": "pip install ecos",
    "gurobi": "pip install gurobipy",
    "highs": "pip install highspy",
    "hpipm": "pip install hpipm_python (built from the hpipm sources, interfaces/python)",
    "jaxopt_osqp": "pip install jaxopt",
    "kvxopt": "pip install kvxopt",
    "mosek": "pip install mosek cvxopt",
    "nppro": "pip install nppro (not on PyPI: from its vendor)",
    "osqp": "pip install osqp",
    "pdhcg": "pip install pdhcg",
    "piqp": "pip install piqp",
    "proxqp": "pip install proxsuite",
    "pyqpmad": "pip install pyqpmad",
    "qpalm": "pip install qpalm",
    "qpax": "pip install qpax",
    "qpoases": "pip install qpoases (built from the qpOASES sources, interfaces/python)",
    "qpswift": "pip install qpSWIFT",
    "qtqp": "pip install qtqp",
    "quadprog": "pip install quadprog",
    "scs": "pip install scs",
    "sip": "pip install sip-qp-python",
}

#: Accuracy settings handed to the qpsolvers backends that take them (``eps`` = target).
_QPSOLVERS_TOLERANCE_OPTIONS: Mapping[str, Mapping[str, str]] = {
    "clarabel": {"tol_feas": "eps", "tol_gap_abs": "eps", "tol_gap_rel": "eps"},
    "daqp": {"primal_tol": "eps"},
    "osqp": {"eps_abs": "eps", "eps_rel": "zero"},
    "piqp": {"eps_abs": "eps", "eps_rel": "zero"},
    "proxqp": {"eps_abs": "eps", "eps_rel": "zero"},
    "qpalm": {"eps_abs": "eps", "eps_rel": "zero"},
    "scs": {"eps_abs": "eps", "eps_rel": "zero"},
}


def known_backends() -> tuple[str, ...]:
    """Every backend name ``hqp`` accepts, installed or not."""
    return (PROXSUITE, *sorted(QPSOLVERS_INSTALL_LINES))


def describe_backends() -> str:
    """The valid backend names for an error message: the installed ones first, then the
    others ``hqp`` knows (each needs its package installed)."""
    installed = available_backends()
    others = [name for name in known_backends() if name not in installed]
    text = f"installed here: {', '.join(installed) or 'none'}"
    if others:
        text += f"; also known (install its package first): {', '.join(others)}"
    return text


def available_backends() -> tuple[str, ...]:
    """The backend names usable on this machine."""
    names: list[str] = []
    if importlib.util.find_spec("proxsuite") is not None:
        names.append(PROXSUITE)
    try:
        import qpsolvers
    except ImportError:
        return tuple(names)
    names.extend(sorted(qpsolvers.available_solvers))
    return tuple(names)


@dataclass(frozen=True)
class QPResult:
    """Outcome of one backend call.

    Attributes:
        x: Primal solution, shape (n_var,); the initial guess (or zeros) when not solved.
        solved: The backend reports an optimal solution to the requested accuracy.
        iterations: Backend iterations (proxsuite) or proximal rounds (qpsolvers).
        message: Why it failed (or a note when solved); empty otherwise.
        duals: Multiplier of each constraint row, shape (n_in,): positive where the
            upper side binds, negative where the lower side binds, 0 when inactive;
            empty when not solved.
    """

    x: FloatArray
    solved: bool
    iterations: int
    message: str = ""
    duals: FloatArray = field(default_factory=lambda: np.zeros(0))


@dataclass
class BackendStatistics:
    """Counters of what a backend did since it was created or reset (diagnostics)."""

    solves: int = 0
    initializations: int = 0
    warm_starts: int = 0
    cold_retries: int = 0
    failures: int = 0


class QPBackend(abc.ABC):
    """Solves ``min ½ xᵀHx + gᵀx  s.t.  l <= C x <= u`` for a numbered slot."""

    name: str = ""

    def __init__(self) -> None:
        self.statistics = BackendStatistics()

    @abc.abstractmethod
    def solve(self, slot: int, hessian: FloatArray, gradient: FloatArray,
              constraint_matrix: FloatArray, lower: FloatArray, upper: FloatArray,
              initial_guess: FloatArray | None = None,
              dual_guess: FloatArray | None = None) -> QPResult:
        """Solve one QP.

        Args:
            slot: Which workspace to use (one per level of the cascade).
            hessian: ``H``, symmetric positive semi-definite, shape (n_var, n_var).
            gradient: ``g``, shape (n_var,).
            constraint_matrix: ``C``, shape (n_in, n_var); n_in may be 0.
            lower: ``l``, shape (n_in,), ``-inf`` allowed.
            upper: ``u``, shape (n_in,), ``inf`` allowed.
            initial_guess: Primal warm start, shape (n_var,), or None.
            dual_guess: Multipliers warm start, shape (n_in,) (sign as in
                :attr:`QPResult.duals`), or None for zeros; backends may ignore it.
        """

    def reset(self) -> None:
        """Forget every workspace and warm start."""
        self.statistics = BackendStatistics()


@dataclass
class _ProxsuiteWorkspace:
    qp: Any
    sizes: tuple[int, int, int]  # (n_var, n_eq, n_in) of the padded problem
    matrix: FloatArray  # padded C, (n_in, n_var)
    lower: FloatArray  # padded l, (n_in,)
    upper: FloatArray  # padded u, (n_in,)
    x: FloatArray
    z: FloatArray
    has_solution: bool = False


@dataclass
class ProxsuiteBackend(QPBackend):
    """Dense ProxQP (proxsuite), one workspace per slot, warm-started across ticks.

    A workspace (``proxsuite.proxqp.dense.QP``) is reused, through ``update`` and a warm
    start, while ``n_var`` does not change and the rows fit: ``n_in`` is padded with free
    rows (zero, ``-inf <= 0 <= inf``) up to a multiple of ``row_block``, so that a working
    set that grows or shrinks by a few rows keeps its workspace. A new workspace is made
    when ``n_var`` changes or the rows do not fit (or would be less than half real).

    Warm starting passes the caller's guesses (else the previous primal solution and zero
    multipliers) to ``solve`` with ``InitialGuess.WARM_START``, rather than using
    ``WARM_START_WITH_PREVIOUS_RESULT``, whose infeasibility test reports false primal
    infeasibility on drifting problems with the default ``eps_primal_inf``.
    ``eps_primal_inf`` and ``eps_dual_inf`` are set to 0: even 1e-14 gives false
    certificates, cold, on the degenerate (nearly point-like) feasible sets of the last
    levels, and the callers' problems are feasible and bounded by construction. The
    duality-gap test is on: without it a warm start can stop at once on a
    non-complementary pair (multipliers on rows that no longer bind), "solved" with a
    wrong solution. A warm solve that is not ``PROXQP_SOLVED`` is retried from a fresh
    workspace (counted in ``statistics.cold_retries``).

    The equilibration (Ruiz preconditioner) is computed when a workspace is initialised
    and kept by ``update``: recomputing it costs more than the solve itself, and any
    positive scaling gives the same solution (residuals are checked unscaled).

    Attributes:
        eps_abs: Absolute primal/dual/duality-gap accuracy (relative ones are 0).
        rho: ProxQP's primal proximal parameter: the ``regularization`` of ``hqp``. It
            makes every subproblem strictly convex; ProxQP's outer loop removes its bias,
            so the optimum is the exact one of the semi-definite problem.
        max_iter: Iteration limit of one solve (converging solves take tens).
        row_block: Rows are padded to a multiple of this.
        options: Further ``qp.settings`` attributes, e.g. ``{"verbose": True}``.
    """

    eps_abs: float = 1e-10
    rho: float = 1e-6
    max_iter: int = 1000
    row_block: int = 8
    options: Mapping[str, Any] = field(default_factory=dict)
    name: str = PROXSUITE

    def __post_init__(self) -> None:
        super().__init__()
        try:
            from proxsuite import proxqp
        except ImportError:
            raise BackendNotInstalledError(PROXSUITE, "pip install proxsuite") from None
        self._proxqp = proxqp
        self._workspaces: dict[int, _ProxsuiteWorkspace] = {}
        self._validate_options()

    def _validate_options(self) -> None:
        probe = self._proxqp.dense.QP(1, 0, 0)
        for key in self.options:
            if not hasattr(probe.settings, key):
                valid = [k for k in dir(probe.settings) if not k.startswith("_")]
                raise SolverError(f"unknown proxsuite setting {key!r}; valid settings: "
                                  f"{', '.join(valid)}")

    def reset(self) -> None:
        super().reset()
        self._workspaces.clear()

    def _new_workspace(self, n_var: int, n_in: int) -> _ProxsuiteWorkspace:
        proxqp = self._proxqp
        padded = -(-n_in // self.row_block) * self.row_block
        # PrimalDualLDLT always: ``Automatic`` picks PrimalLDLT when rows outnumber
        # variables, and PrimalLDLT stalls at the iteration limit on the nearly point-like
        # feasible sets of the last levels (where PrimalDualLDLT converges in a few steps).
        qp = proxqp.dense.QP(n_var, 0, padded, False, proxqp.dense.HessianType.Dense,
                             proxqp.dense.DenseBackend.PrimalDualLDLT)
        settings = qp.settings
        settings.eps_abs = self.eps_abs
        settings.eps_rel = 0.0
        settings.eps_primal_inf = 0.0
        settings.eps_dual_inf = 0.0
        settings.check_duality_gap = True
        settings.eps_duality_gap_abs = self.eps_abs
        settings.eps_duality_gap_rel = 0.0
        settings.max_iter = self.max_iter
        settings.verbose = False
        for key, value in self.options.items():
            setattr(settings, key, value)
        self.statistics.initializations += 1
        return _ProxsuiteWorkspace(qp, (n_var, 0, padded), np.zeros((padded, n_var)),
                                   np.full(padded, -np.inf), np.full(padded, np.inf),
                                   np.zeros(n_var), np.zeros(padded))

    def solve(self, slot: int, hessian: FloatArray, gradient: FloatArray,
              constraint_matrix: FloatArray, lower: FloatArray, upper: FloatArray,
              initial_guess: FloatArray | None = None,
              dual_guess: FloatArray | None = None) -> QPResult:
        self.statistics.solves += 1
        n_var, n_in = int(hessian.shape[0]), int(constraint_matrix.shape[0])
        workspace = self._workspaces.get(slot)
        fits = (workspace is not None and workspace.sizes[0] == n_var
                and n_in <= workspace.sizes[2] <= max(2 * n_in, n_in + self.row_block))
        if workspace is not None and fits and workspace.has_solution:
            self.statistics.warm_starts += 1
            result = self._run(workspace, hessian, gradient, constraint_matrix, lower, upper,
                               initial_guess, dual_guess, warm=True)
            if result.solved:
                return result
            logger.debug("proxsuite slot %d: warm solve gave %s, retrying cold", slot,
                         result.message)
            self.statistics.cold_retries += 1
            initial_guess = dual_guess = None
        workspace = self._new_workspace(n_var, n_in)
        self._workspaces[slot] = workspace
        result = self._run(workspace, hessian, gradient, constraint_matrix, lower, upper,
                           initial_guess, dual_guess, warm=False)
        if not result.solved and (initial_guess is not None or dual_guess is not None):
            # A poor guess (multipliers of rows that changed) can stall ProxQP: once more
            # from nothing.
            self.statistics.cold_retries += 1
            workspace = self._new_workspace(n_var, n_in)
            self._workspaces[slot] = workspace
            result = self._run(workspace, hessian, gradient, constraint_matrix, lower, upper,
                               None, None, warm=False)
        if not result.solved:
            self.statistics.failures += 1
        return result

    def _run(self, workspace: _ProxsuiteWorkspace, hessian: FloatArray, gradient: FloatArray,
             constraint_matrix: FloatArray, lower: FloatArray, upper: FloatArray,
             initial_guess: FloatArray | None, dual_guess: FloatArray | None, *,
             warm: bool) -> QPResult:
        proxqp = self._proxqp
        qp = workspace.qp
        n_in = constraint_matrix.shape[0]
        padded = workspace.sizes[2]
        # Real rows first, free rows after.
        workspace.matrix[:n_in] = constraint_matrix
        workspace.matrix[n_in:] = 0.0
        workspace.lower[:n_in] = lower
        workspace.lower[n_in:] = -np.inf
        workspace.upper[:n_in] = upper
        workspace.upper[n_in:] = np.inf
        matrix = workspace.matrix if padded else None
        low = workspace.lower if padded else None
        up = workspace.upper if padded else None
        x_guess = initial_guess if initial_guess is not None else workspace.x
        z_guess = np.zeros(padded)
        if dual_guess is not None:
            z_guess[:n_in] = dual_guess
        try:
            if warm:
                qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
                qp.update(hessian, gradient, None, None, matrix, low, up)
                qp.solve(x_guess, np.zeros(0), z_guess)
            else:
                qp.init(hessian, gradient, None, None, matrix, low, up, rho=self.rho)
                if initial_guess is not None:
                    qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
                    qp.solve(initial_guess, np.zeros(0), z_guess)
                else:
                    qp.settings.initial_guess = proxqp.InitialGuess.NO_INITIAL_GUESS
                    qp.solve()
        except (RuntimeError, ValueError, TypeError) as exc:  # errors of the bindings
            workspace.has_solution = False
            return QPResult(x_guess.copy(), False, 0,
                            f"proxsuite raised {type(exc).__name__}: {exc}")
        info = qp.results.info
        iterations = int(info.iter)
        x = np.array(qp.results.x, dtype=np.float64)
        solved = info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
        message = ""
        if info.status == proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED:
            # Degenerate vertices can keep the duality gap just above eps_abs while the
            # residuals have converged; such a point is accepted, a far-off gap is not.
            gap_ok = abs(info.duality_gap) <= 100.0 * self.eps_abs * max(1.0, abs(info.objValue))
            solved = info.pri_res <= self.eps_abs and info.dua_res <= self.eps_abs and gap_ok
            message = f"accepted at the iteration limit (duality gap {info.duality_gap:.3g})"
        solved = solved and bool(np.isfinite(x).all())
        if not solved:
            workspace.has_solution = False
            return QPResult(x_guess.copy(), False, iterations,
                            f"proxsuite status {info.status.name} after {iterations} iterations "
                            f"(primal residual {info.pri_res:.3g}, dual residual {info.dua_res:.3g})")
        workspace.x = x
        workspace.z = np.array(qp.results.z, dtype=np.float64)
        workspace.has_solution = True
        return QPResult(x, True, iterations, message, duals=workspace.z[:n_in].copy())


@dataclass
class QpsolversBackend(QPBackend):
    """Any backend of qpsolvers, by name, through ``qpsolvers.solve_problem``.

    Many backends require a strictly convex Hessian (quadprog, qpOASES, ...). Each call
    therefore runs the proximal-point iteration

    .. math::

        x_{j+1} = \\arg\\min_x \\tfrac12 x^\\top H x + g^\\top x
                   + \\tfrac{\\mu}{2} \\lVert x - x_j \\rVert^2
                   \\quad\\text{s.t.}\\quad l \\le C x \\le u ,

    from the initial guess, until ``||x_{j+1} - x_j||_inf <= eps_abs`` (at most
    ``max_rounds`` rounds). Each round is strictly convex, and the iteration converges to an
    exact optimum of the semi-definite problem (the bias of a plain Tikhonov term does not
    remain). ``iterations`` reports the rounds.

    Attributes:
        name: qpsolvers backend name, one of ``qpsolvers.available_solvers``.
        eps_abs: Accuracy asked of the backend where it takes one, and the stopping
            threshold of the proximal rounds.
        mu: Proximal weight (the ``regularization`` of ``hqp``).
        max_rounds: Limit on proximal rounds.
        options: Keyword arguments forwarded to the backend (override the defaults).
    """

    name: str = "daqp"
    eps_abs: float = 1e-10
    mu: float = 1e-6
    max_rounds: int = 50
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__init__()
        import qpsolvers

        self._qpsolvers = qpsolvers
        self._kwargs: dict[str, Any] = {}
        values = {"eps": self.eps_abs, "zero": 0.0}
        for key, value in _QPSOLVERS_TOLERANCE_OPTIONS.get(self.name, {}).items():
            self._kwargs[key] = values[value]
        self._kwargs.update(self.options)

    def solve(self, slot: int, hessian: FloatArray, gradient: FloatArray,
              constraint_matrix: FloatArray, lower: FloatArray, upper: FloatArray,
              initial_guess: FloatArray | None = None,
              dual_guess: FloatArray | None = None) -> QPResult:
        self.statistics.solves += 1
        n_var = hessian.shape[0]
        finite_upper = np.isfinite(upper)
        finite_lower = np.isfinite(lower)
        # l <= C x <= u as G x <= h, finite sides only.
        G = np.vstack((constraint_matrix[finite_upper], -constraint_matrix[finite_lower]))  # (k, n_var)
        h = np.concatenate((upper[finite_upper], -lower[finite_lower]))  # (k,)
        P = hessian + self.mu * np.eye(n_var)  # (n_var, n_var)
        x = np.zeros(n_var) if initial_guess is None else np.array(initial_guess, dtype=np.float64)
        start = x.copy()
        for rounds in range(1, self.max_rounds + 1):
            problem = self._qpsolvers.Problem(P, gradient - self.mu * x,
                                              G if G.shape[0] else None, h if h.shape[0] else None)
            try:
                solution = self._qpsolvers.solve_problem(problem, solver=self.name, initvals=x,
                                                         **self._kwargs)
            except Exception as exc:
                self.statistics.failures += 1
                return QPResult(start, False, rounds,
                                f"qpsolvers backend {self.name!r} raised {type(exc).__name__}: {exc}")
            if not solution.found or solution.x is None or not np.all(np.isfinite(solution.x)):
                self.statistics.failures += 1
                return QPResult(start, False, rounds,
                                f"qpsolvers backend {self.name!r} found no solution")
            step = float(np.max(np.abs(solution.x - x))) if n_var else 0.0
            x = np.asarray(solution.x, dtype=np.float64)
            if step <= self.eps_abs:
                return QPResult(x, True, rounds, duals=self._duals(solution.z, finite_upper,
                                                                   finite_lower))
        return QPResult(x, True, self.max_rounds,
                        f"proximal rounds stopped at the limit of {self.max_rounds}",
                        self._duals(solution.z, finite_upper, finite_lower))

    @staticmethod
    def _duals(z: FloatArray | None, finite_upper: np.ndarray,
               finite_lower: np.ndarray) -> FloatArray:
        """Row multipliers (upper positive, lower negative) from those of ``G x <= h``."""
        duals = np.zeros(finite_upper.shape[0])
        if z is None or not np.all(np.isfinite(z)):
            return duals
        k = int(np.count_nonzero(finite_upper))
        duals[finite_upper] += z[:k]
        duals[finite_lower] -= z[k:]
        return duals


def make_backend(name: str, *, eps_abs: float = 1e-10, regularization: float = 1e-6,
                 options: Mapping[str, Any] | None = None) -> QPBackend:
    """The backend called ``name``.

    Raises:
        UnknownBackendError: ``name`` is neither ``proxsuite`` nor a qpsolvers backend.
        BackendNotInstalledError: the backend exists but its package is not installed
            (the message gives the ``pip install`` line).
    """
    options = dict(options or {})
    if name == PROXSUITE:
        return ProxsuiteBackend(eps_abs=eps_abs, rho=regularization, options=options)
    try:
        import qpsolvers
    except ImportError:
        if name in QPSOLVERS_INSTALL_LINES:
            raise BackendNotInstalledError(
                name, f"pip install qpsolvers && {QPSOLVERS_INSTALL_LINES[name]}") from None
        raise UnknownBackendError(name, describe_backends()) from None
    if name in qpsolvers.available_solvers:
        return QpsolversBackend(name=name, eps_abs=eps_abs, mu=regularization, options=options)
    if name in QPSOLVERS_INSTALL_LINES:
        raise BackendNotInstalledError(name, QPSOLVERS_INSTALL_LINES[name])
    raise UnknownBackendError(name, describe_backends())

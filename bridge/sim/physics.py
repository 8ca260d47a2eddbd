"""Stability of a structure: the contact-force feasibility problem (docs/task-and-physics.md#stability).

One formulation, two solver paths:

- :func:`solve_cvxpy` states the problem block by block in cvxpy (the readable reference; any installed
  cvxpy solver, default CLARABEL);
- :func:`solve_clarabel` assembles the same problem as sparse matrices with numpy and calls Clarabel
  directly (about 5× faster; the simulator's default).

Both return a :class:`StabilityResult`. A structure is *stable* exactly when the problem is feasible.
Solver trouble (neither a solution nor a proof of infeasibility) is its own verdict, ``TROUBLE``.

``AlmostSolved`` (Clarabel's "solved to reduced tolerances", cvxpy's ``optimal_inaccurate``) counts as
stable only when the returned forces satisfy every constraint of the problem to
:data:`FEASIBILITY_TOLERANCE` by our own check; otherwise it is ``TROUBLE``. Likewise
``AlmostPrimalInfeasible`` is ``TROUBLE``: a reduced-accuracy infeasibility certificate is not a verdict we
want to train on.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import scipy.sparse as sp

ROBOT_MAX_FORCE = 1000.0
ROBOT_MAX_TORQUE = 0.0  # a robot is a pin at the block's centroid: force, no torque
FEASIBILITY_TOLERANCE = 1e-6

STABLE, UNSTABLE, TROUBLE = "stable", "unstable", "trouble"
VERDICTS = (STABLE, UNSTABLE, TROUBLE)


class SolverTroubleError(RuntimeError):
    """Raised when no solver could decide whether a structure stands."""


@dataclasses.dataclass(frozen=True)
class Structure:
    """What the stability problem needs of a structure.

    Contact points are listed with the block that *owns* them (the newer block, resting on ``support``).

    Attributes:
        masses: mass of each placed block, shape ``(B,)``.
        centroids: centre of mass of each block, shape ``(B, 2)``.
        owner: block index of each contact point, shape ``(K,)``.
        support: block index the owner rests on at that point, ``-1`` for a support, shape ``(K,)``.
        points: world position of each contact point, shape ``(K, 2)``.
        normals: unit normal of the supporting face, pointing into the owner, shape ``(K, 2)``.
        tangents: unit tangent of the contact face, shape ``(K, 2)``.
        friction: friction coefficient μ at each point (the owner's μ), shape ``(K,)``.
    """

    masses: np.ndarray
    centroids: np.ndarray
    owner: np.ndarray
    support: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    tangents: np.ndarray
    friction: np.ndarray

    @property
    def num_blocks(self) -> int:
        """Number of placed blocks."""
        return int(self.masses.shape[0])

    @property
    def num_points(self) -> int:
        """Number of contact points."""
        return int(self.owner.shape[0])


@dataclasses.dataclass(frozen=True)
class StabilityResult:
    """The outcome of one stability check.

    Attributes:
        verdict: ``"stable"``, ``"unstable"`` or ``"trouble"``.
        solver_status: the solver's own status string.
        objective: the optimum (sum of all force variables), ``None`` unless a solution was accepted.
        normal_forces: normal force at each contact point, ``(K,)`` (``None`` without a solution).
        friction_forces: signed friction ``f⁺ − f⁻`` along each point's tangent, ``(K,)``.
        robot_forces: per robot ``(X, Y, M)``, shape ``(2, 3)``.
        solver: which path produced it (``"clarabel"``, ``"cvxpy:<SOLVER>"``, ``"highs"``).
    """

    verdict: str
    solver_status: str
    objective: float | None
    normal_forces: np.ndarray | None = None
    friction_forces: np.ndarray | None = None
    robot_forces: np.ndarray | None = None
    solver: str = ""

    @property
    def stable(self) -> bool:
        """True when the structure stands (the problem is feasible)."""
        return self.verdict == STABLE


def _cross(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """2-D cross product ``pₓF_y − p_yFₓ`` (moment about the world origin), row-wise."""
    return p[..., 0] * f[..., 1] - p[..., 1] * f[..., 0]


def _check_holding(structure: Structure, holding: Sequence[int | None]) -> tuple[int | None, ...]:
    holding = tuple(holding)
    if len(holding) != 2:
        raise ValueError(f"holding must name one block (or None) per robot, two in all; got {holding!r}")
    for h in holding:
        if h is not None and not 0 <= h < structure.num_blocks:
            raise ValueError(f"a robot holds block {h}, but the structure has blocks 0..{structure.num_blocks - 1}")
    return holding


# --------------------------------------------------------------------------------------------------
# The fast path: sparse matrices assembled with numpy, Clarabel called directly.
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LinearProgram:
    """``min cᵀx`` subject to ``a x + s = b`` with ``s`` in (zero cone)^n_eq × (nonnegative cone)^n_ub.

    That is Clarabel's standard form. Rows: ``3B`` equilibrium equations (force x, force y, moment per
    block), then ``K`` friction cones ``f⁺ + f⁻ − μn ≤ 0``, then the robots' force limits, then ``−x ≤ 0``.
    Variables: per contact point ``(n, f⁺, f⁻)``, then per holding robot ``(X⁺, X⁻, Y⁺, Y⁻)``. The torque
    parts ``M±`` are bounded by ``0 ≤ M± ≤ 0`` and the six variables of a robot that holds nothing are 0,
    so both are left out: the feasible set and the optimum are those of the full problem.
    """

    c: np.ndarray
    a: sp.csc_matrix
    b: np.ndarray
    n_eq: int
    holders: tuple[int, ...]  # robots that hold a block, in variable order

    @property
    def n_ub(self) -> int:
        """Number of inequality rows."""
        return self.a.shape[0] - self.n_eq


def build_linear_program(structure: Structure, holding: Sequence[int | None]) -> LinearProgram:
    """Assemble the contact-force problem of ``structure`` with the robots holding ``holding``.

    The matrix is written column by column straight into CSC arrays (no COO conversion, no stacking):
    this assembly is most of the cost of a stability check that is not spent in the solver.
    """
    holding = _check_holding(structure, holding)
    k, nb = structure.num_points, structure.num_blocks
    holders = tuple(r for r, h in enumerate(holding) if h is not None)
    n_rob = 4 * len(holders)
    n_vars, n_eq = 3 * k + n_rob, 3 * nb
    fric_row0, robot_row0 = n_eq, n_eq + k
    nonneg_row0 = robot_row0 + n_rob

    # A point's three columns (n, f+, f-) push along (ν, τ, −τ): entries (Fx, Fy, moment) per block.
    directions = np.stack([structure.normals, structure.tangents, -structure.tangents], axis=1)  # (K,3,2)
    moments = _cross(structure.points[:, None, :], directions)
    coeffs = np.concatenate([directions, moments[..., None]], axis=2)  # (K, var, part)
    part = np.arange(3)
    # Eight slots per column, in increasing row order: the supporting block's rows (−F; absent for a
    # support, which is always older, so lower rows), the owner's rows (+F), the friction row, x ≥ 0.
    rows = np.empty((k, 3, 8), dtype=np.int64)
    vals = np.empty((k, 3, 8))
    rows[:, :, 0:3] = (3 * structure.support[:, None] + part)[:, None, :]
    rows[:, :, 3:6] = (3 * structure.owner[:, None] + part)[:, None, :]
    rows[:, :, 6] = (fric_row0 + np.arange(k))[:, None]
    rows[:, :, 7] = nonneg_row0 + np.arange(3 * k).reshape(k, 3)
    vals[:, :, 0:3] = -coeffs
    vals[:, :, 3:6] = coeffs
    vals[:, :, 6] = 1.0
    vals[:, 0, 6] = -structure.friction
    vals[:, :, 7] = -1.0
    keep = np.ones((k, 3, 8), dtype=bool)
    keep[:, :, 0:3] = (structure.support >= 0)[:, None, None]
    counts = keep.sum(axis=2).ravel()

    robot_rows, robot_vals = [], []
    for i, r in enumerate(holders):
        # Robot r pins block h at its centroid c: force (X, Y), moment c × (X, Y); then its limit, x ≥ 0.
        h = holding[r]
        cx, cy = structure.centroids[h]
        for j, (fx, fy) in enumerate(((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))):
            col = 3 * k + 4 * i + j
            eq_rows = [3 * h, 3 * h + 2] if fx else [3 * h + 1, 3 * h + 2]
            eq_vals = [fx, -cy * fx] if fx else [fy, cx * fy]
            robot_rows += eq_rows + [robot_row0 + 4 * i + j, nonneg_row0 + col]
            robot_vals += eq_vals + [1.0, -1.0]
    indices = np.concatenate([rows[keep], np.array(robot_rows, dtype=np.int64)])
    data = np.concatenate([vals[keep], np.array(robot_vals)])
    indptr = np.concatenate([[0], np.cumsum(np.concatenate([counts, np.full(n_rob, 4)]))])
    a = sp.csc_matrix((data, indices, indptr), shape=(nonneg_row0 + n_vars, n_vars))
    b = np.zeros(nonneg_row0 + n_vars)
    b[0:n_eq:3], b[1:n_eq:3] = 0.0, structure.masses
    b[2:n_eq:3] = structure.masses * structure.centroids[:, 0]
    b[robot_row0:nonneg_row0] = ROBOT_MAX_FORCE
    return LinearProgram(np.ones(n_vars), a, b, n_eq, holders)


def constraint_violation(lp: LinearProgram, x: np.ndarray) -> float:
    """Largest violation of any constraint of ``lp`` at ``x`` (equalities, inequalities, x ≥ 0)."""
    residual = lp.a @ x - lp.b
    eq = float(np.max(np.abs(residual[: lp.n_eq]), initial=0.0))
    return max(eq, float(np.max(residual[lp.n_eq :], initial=0.0)))


def _result_from_solution(lp: LinearProgram, k: int, x: np.ndarray, status: str, solver: str) -> StabilityResult:
    forces = x[: 3 * k].reshape(k, 3)
    robot = np.zeros((2, 3))
    for i, r in enumerate(lp.holders):
        xp, xm, yp, ym = x[3 * k + 4 * i : 3 * k + 4 * i + 4]
        robot[r] = (xp - xm, yp - ym, 0.0)
    return StabilityResult(
        STABLE, status, float(lp.c @ x), forces[:, 0].copy(), forces[:, 1] - forces[:, 2], robot, solver
    )


def classify_clarabel(lp: LinearProgram, k: int, status: str, x: np.ndarray | None) -> StabilityResult:
    """Turn a Clarabel status (and its primal point) into a verdict; see the module docstring."""
    if status == "Solved" or (
        status == "AlmostSolved" and x is not None and constraint_violation(lp, x) <= FEASIBILITY_TOLERANCE
    ):
        return _result_from_solution(lp, k, np.asarray(x), status, "clarabel")
    if status == "PrimalInfeasible":
        return StabilityResult(UNSTABLE, status, None, solver="clarabel")
    return StabilityResult(TROUBLE, status, None, solver="clarabel")


def solve_clarabel(structure: Structure, holding: Sequence[int | None] = (None, None)) -> StabilityResult:
    """Solve the stability problem by calling Clarabel on the assembled sparse matrices."""
    import clarabel

    lp = build_linear_program(structure, holding)
    n = lp.c.shape[0]
    cones = [clarabel.ZeroConeT(lp.n_eq), clarabel.NonnegativeConeT(lp.n_ub)]
    solver = clarabel.DefaultSolver(sp.csc_matrix((n, n)), lp.c, lp.a, lp.b, cones, _clarabel_settings())
    solution = solver.solve()
    return classify_clarabel(lp, structure.num_points, str(solution.status), np.asarray(solution.x))


_SETTINGS = None


def _clarabel_settings():
    global _SETTINGS
    if _SETTINGS is None:
        import clarabel

        _SETTINGS = clarabel.DefaultSettings()
        _SETTINGS.verbose = False
    return _SETTINGS


def solve_highs(structure: Structure, holding: Sequence[int | None] = (None, None)) -> StabilityResult:
    """Solve the same matrices with HiGHS (scipy's ``linprog``): the fallback when Clarabel is in trouble."""
    from scipy.optimize import linprog

    lp = build_linear_program(structure, holding)
    a, b, m = lp.a.tocsr(), lp.b, lp.n_eq
    res = linprog(lp.c, A_ub=a[m:], b_ub=b[m:], A_eq=a[:m], b_eq=b[:m], bounds=(None, None), method="highs")
    if res.status == 0:
        return _result_from_solution(lp, structure.num_points, res.x, "optimal", "highs")
    if res.status == 2:
        return StabilityResult(UNSTABLE, "infeasible", None, solver="highs")
    return StabilityResult(TROUBLE, f"status {res.status}: {res.message}", None, solver="highs")


# --------------------------------------------------------------------------------------------------
# The reference: the same problem stated in cvxpy, block by block.
# --------------------------------------------------------------------------------------------------
def solve_cvxpy(
    structure: Structure, holding: Sequence[int | None] = (None, None), solver: str = "CLARABEL"
) -> StabilityResult:
    """State the contact-force problem in cvxpy, as in docs/task-and-physics.md#stability, and solve it with ``solver``."""
    import cvxpy as cp

    holding = _check_holding(structure, holding)
    k, nb = structure.num_points, structure.num_blocks
    n, f_plus, f_minus = (cp.Variable(k, nonneg=True, name=v) for v in ("n", "f_plus", "f_minus"))
    # Per robot r: X+, X-, Y+, Y-, M+, M- (columns), robots as rows.
    robot = cp.Variable((2, 6), nonneg=True, name="robot")
    held = np.array([h is not None for h in holding])
    constraints = [f_plus + f_minus <= cp.multiply(structure.friction, n)]  # friction cones
    if held.any():
        constraints += [robot[held, :4] <= ROBOT_MAX_FORCE, robot[held, 4:] <= ROBOT_MAX_TORQUE]
    if (~held).any():
        constraints.append(robot[~held, :] == 0)  # a robot that holds nothing exerts nothing

    # Force on the owner of each point: F = n ν + (f+ − f−) τ; its moment about the origin p × F.
    friction = f_plus - f_minus
    fx = cp.multiply(structure.normals[:, 0], n) + cp.multiply(structure.tangents[:, 0], friction)
    fy = cp.multiply(structure.normals[:, 1], n) + cp.multiply(structure.tangents[:, 1], friction)
    moment = cp.multiply(structure.points[:, 0], fy) - cp.multiply(structure.points[:, 1], fx)
    # sign[b, j] = +1 if point j is b's own (C(b)), −1 if a later block rests on b there (C′(b)).
    sign = np.zeros((nb, k))
    sign[structure.owner, np.arange(k)] = 1.0
    rests = structure.support >= 0
    sign[structure.support[rests], np.flatnonzero(rests)] = -1.0
    # hold[b, r] = 1 if robot r holds block b; it pins b at its centroid c_b.
    hold = np.zeros((nb, 2))
    pin = np.zeros((2, 2))
    for r, h in enumerate(holding):
        if h is not None:
            hold[h, r] = 1.0
            pin[r] = structure.centroids[h]
    x, y, m = robot[:, 0] - robot[:, 1], robot[:, 2] - robot[:, 3], robot[:, 4] - robot[:, 5]
    robot_moment = cp.multiply(pin[:, 0], y) - cp.multiply(pin[:, 1], x) + m
    mass, cx = structure.masses, structure.centroids[:, 0]
    constraints += [
        sign @ fx + hold @ x == 0,
        sign @ fy + hold @ y == mass,
        sign @ moment + hold @ robot_moment == mass * cx,
    ]

    objective = cp.sum(n) + cp.sum(f_plus) + cp.sum(f_minus) + cp.sum(robot)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    name = f"cvxpy:{solver}"
    try:
        problem.solve(solver=solver)
    except cp.error.SolverError as exc:
        return StabilityResult(TROUBLE, f"solver error: {exc}", None, solver=name)
    status = problem.status
    if status == cp.INFEASIBLE:
        return StabilityResult(UNSTABLE, status, None, solver=name)
    if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        values = np.concatenate([n.value, f_plus.value, f_minus.value, robot.value.ravel()])
        accepted = status == cp.OPTIMAL or (
            all(np.max(c.violation(), initial=0.0) <= FEASIBILITY_TOLERANCE for c in constraints)
            and values.min(initial=0.0) >= -FEASIBILITY_TOLERANCE
        )
        if accepted:
            forces = robot.value
            robot_forces = np.stack(
                [forces[:, 0] - forces[:, 1], forces[:, 2] - forces[:, 3], forces[:, 4] - forces[:, 5]], axis=1
            )
            return StabilityResult(
                STABLE, status, float(problem.value), n.value.copy(), f_plus.value - f_minus.value, robot_forces, name
            )
    return StabilityResult(TROUBLE, status, None, solver=name)


BACKENDS = ("clarabel", "cvxpy")


def solve_stability(
    structure: Structure,
    holding: Sequence[int | None] = (None, None),
    backend: str = "clarabel",
    solver: str = "CLARABEL",
) -> StabilityResult:
    """Solve the stability problem with ``backend`` (``"clarabel"``: fast path; ``"cvxpy"``: reference).

    Raises:
        ValueError: for an unknown backend or a bad holding configuration.
    """
    if backend == "clarabel":
        return solve_clarabel(structure, holding)
    if backend == "cvxpy":
        return solve_cvxpy(structure, holding, solver=solver)
    raise ValueError(f"unknown stability backend {backend!r}; allowed: {', '.join(BACKENDS)}")

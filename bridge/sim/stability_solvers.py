"""The solvers that decide the stability problem of :mod:`bridge.sim.physics`: one formulation, two solver paths.

- :func:`solve_cvxpy` states the problem block by block in cvxpy (the readable reference; any installed
  cvxpy solver, default CLARABEL);
- :func:`solve_clarabel` hands the same problem, assembled as sparse matrices by
  :func:`~bridge.sim.physics.build_linear_program`, to Clarabel directly (about 5× faster; the simulator's
  default);
- :func:`solve_highs` solves those matrices with HiGHS: the fallback when Clarabel is in trouble.

All return a :class:`~bridge.sim.physics.StabilityResult`. A structure is *stable* exactly when the problem
is feasible. Solver trouble (neither a solution nor a proof of infeasibility) is its own verdict, ``TROUBLE``.

``AlmostSolved`` (Clarabel's "solved to reduced tolerances", cvxpy's ``optimal_inaccurate``) counts as
stable only when the returned forces satisfy every constraint of the problem to
:data:`FEASIBILITY_TOLERANCE` by our own check; otherwise it is ``TROUBLE``. Likewise
``AlmostPrimalInfeasible`` is ``TROUBLE``: a reduced-accuracy infeasibility certificate is not a verdict we
want to train on.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.sparse as sp

from bridge.sim.physics import (
    ROBOT_MAX_FORCE,
    ROBOT_MAX_TORQUE,
    STABLE,
    TROUBLE,
    UNSTABLE,
    LinearProgram,
    StabilityResult,
    Structure,
    build_linear_program,
    check_holding,
    constraint_violation,
    result_from_solution,
)

FEASIBILITY_TOLERANCE = 1e-6


# --------------------------------------------------------------------------------------------------
# The fast path: Clarabel called directly on the assembled matrices, and HiGHS behind it.
# --------------------------------------------------------------------------------------------------
def classify_clarabel(lp: LinearProgram, k: int, status: str, x: np.ndarray | None) -> StabilityResult:
    """Turn a Clarabel status (and its primal point) into a verdict; see the module docstring."""
    if status == "Solved" or (
        status == "AlmostSolved" and x is not None and constraint_violation(lp, x) <= FEASIBILITY_TOLERANCE
    ):
        return result_from_solution(lp, k, np.asarray(x), status, "clarabel")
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
        return result_from_solution(lp, structure.num_points, res.x, "optimal", "highs")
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

    holding = check_holding(structure, holding)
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

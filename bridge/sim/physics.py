"""The stability problem of a structure: what it is built from, its verdict, and its assembly as a linear program.

A structure is *stable* exactly when a set of contact forces balances every block
(docs/task-and-physics.md#stability). This module states that problem: :class:`Structure` (the blocks and
their contact points, as the problem sees them), :class:`StabilityResult` (the verdict and the forces), and
:func:`build_linear_program`, the problem as sparse matrices in Clarabel's standard form, with
:func:`constraint_violation` to check a solution against it. The solvers that decide it are in
:mod:`bridge.sim.stability_solvers`.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import scipy.sparse as sp

ROBOT_MAX_FORCE = 1000.0
ROBOT_MAX_TORQUE = 0.0  # a robot is a pin at the block's centroid: force, no torque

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


def check_holding(structure: Structure, holding: Sequence[int | None]) -> tuple[int | None, ...]:
    """``holding`` as a tuple, one block index (or ``None``) per robot.

    Raises:
        ValueError: unless it names two robots, each holding nothing or a block of ``structure``.
    """
    holding = tuple(holding)
    if len(holding) != 2:
        raise ValueError(f"holding must name one block (or None) per robot, two in all; got {holding!r}")
    for h in holding:
        if h is not None and not 0 <= h < structure.num_blocks:
            raise ValueError(f"a robot holds block {h}, but the structure has blocks 0..{structure.num_blocks - 1}")
    return holding


# --------------------------------------------------------------------------------------------------
# The problem as sparse matrices, assembled with numpy (what the direct Clarabel path and HiGHS solve).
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
    holding = check_holding(structure, holding)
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


def result_from_solution(lp: LinearProgram, k: int, x: np.ndarray, status: str, solver: str) -> StabilityResult:
    """The stable verdict with the forces read from ``x``, a solution of ``lp`` for ``k`` contact points."""
    forces = x[: 3 * k].reshape(k, 3)
    robot = np.zeros((2, 3))
    for i, r in enumerate(lp.holders):
        xp, xm, yp, ym = x[3 * k + 4 * i : 3 * k + 4 * i + 4]
        robot[r] = (xp - xm, yp - ym, 0.0)
    return StabilityResult(
        STABLE, status, float(lp.c @ x), forces[:, 0].copy(), forces[:, 1] - forces[:, 2], robot, solver
    )

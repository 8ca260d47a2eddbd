"""The contact-force stability problem: regression values and agreement of the two solver paths."""

import dataclasses

import numpy as np
import pytest

from bridge.sim import BridgeSim, StabilityCache, TaskSettings, physics, stability_solvers
from bridge.sim.physics import STABLE, TROUBLE, UNSTABLE, build_linear_program, constraint_violation
from bridge.sim.stability_solvers import classify_clarabel, solve_clarabel, solve_cvxpy, solve_highs, solve_stability

ARCH_OPTIMUM = 30.0194708774847


def built(gap, directions, **settings):
    sim = BridgeSim(gap, TaskSettings(**settings))
    for d in directions:
        sim.step(d)
    return sim


def test_one_hexagon_on_the_right_support_rests_on_two_normal_forces_of_three():
    structure = built(3, [1]).structure()
    for solve in (solve_clarabel, solve_cvxpy, solve_highs):
        result = solve(structure)
        assert result.verdict == STABLE
        assert result.objective == pytest.approx(6.0, rel=1e-6)
        np.testing.assert_allclose(structure.points[:, 0], [14.1, 14.9])
        np.testing.assert_allclose(result.normal_forces, [3.0, 3.0], atol=1e-5)
        np.testing.assert_allclose(result.friction_forces, [0.0, 0.0], atol=1e-5)


@pytest.mark.parametrize("gap", [1, 2])
@pytest.mark.parametrize("solve", [solve_clarabel, solve_cvxpy, solve_highs])
def test_three_block_arch_stands_with_the_regression_optimum(gap, solve):
    sim = built(gap, [1, 2, 3])
    assert sim.success
    result = solve(sim.structure(), (None, None))
    assert result.stable
    assert result.objective == pytest.approx(ARCH_OPTIMUM, rel=1e-6)


def test_arch_at_gap_three_touches_only_at_a_vertex_connected_but_not_stable():
    sim = built(3, [1, 2, 3])
    assert sim.connected and not sim.done
    for solve in (solve_clarabel, solve_cvxpy, solve_highs):
        assert solve(sim.structure(), (None, None)).verdict == UNSTABLE
    # Held by the robots it stands.
    assert sim.check_stability().stable


def random_configurations(count, seed=0):
    """(structure, holding) pairs met in random play, with random subsets of robots holding."""
    rng = np.random.default_rng(seed)
    configs = []
    cache = StabilityCache()
    while len(configs) < count:
        sim = BridgeSim(gap=int(rng.integers(1, 8)), cache=cache)
        while not sim.done and len(configs) < count:
            sim.step(int(rng.choice(np.flatnonzero(sim.valid_directions()))))
            if sim.num_blocks:
                holding = [h if rng.random() < 0.6 else None for h in sim.holding]
                configs.append((sim.structure(), tuple(holding)))
    return configs


@pytest.mark.slow
def test_fast_path_and_cvxpy_agree_on_a_thousand_random_structures():
    verdicts = {STABLE: 0, UNSTABLE: 0}
    for structure, holding in random_configurations(1000):
        fast = solve_clarabel(structure, holding)
        reference = solve_cvxpy(structure, holding)
        assert fast.verdict == reference.verdict != TROUBLE, (holding, fast, reference)
        if fast.stable:
            assert fast.objective == pytest.approx(reference.objective, rel=1e-6)
        verdicts[fast.verdict] += 1
    # The sample must exercise both verdicts to mean anything.
    assert verdicts[STABLE] > 100 and verdicts[UNSTABLE] > 100, verdicts


def test_cvxpy_path_takes_any_installed_solver():
    structure = built(1, [1, 2, 3]).structure()
    assert solve_cvxpy(structure, solver="HIGHS").objective == pytest.approx(ARCH_OPTIMUM, rel=1e-6)
    sim = built(1, [1, 2], backend="cvxpy", solver="HIGHS")
    assert sim.step(3).success


def test_friction_is_monotone_stable_at_half_implies_stable_at_point_seven():
    checked = 0
    for structure, holding in random_configurations(400, seed=1):
        low = dataclasses.replace(structure, friction=np.full(structure.num_points, 0.5))
        if solve_clarabel(low, holding).stable:
            checked += 1
            assert solve_clarabel(structure, holding).stable
    assert checked > 50


def test_less_friction_makes_some_structures_fall():
    falls = sum(
        not solve_clarabel(dataclasses.replace(s, friction=np.zeros(s.num_points)), h).stable
        and solve_clarabel(s, h).stable
        for s, h in random_configurations(200, seed=2)
    )
    assert falls > 0


def test_solution_satisfies_every_constraint():
    for structure, holding in random_configurations(50, seed=3):
        lp = build_linear_program(structure, holding)
        result = solve_clarabel(structure, holding)
        if result.stable:
            import clarabel

            n = lp.c.size
            cones = [clarabel.ZeroConeT(lp.n_eq), clarabel.NonnegativeConeT(lp.n_ub)]
            sol = clarabel.DefaultSolver(
                physics.sp.csc_matrix((n, n)), lp.c, lp.a, lp.b, cones, stability_solvers._clarabel_settings()
            ).solve()
            assert constraint_violation(lp, np.asarray(sol.x)) < 1e-6


def test_almost_solved_counts_as_stable_only_if_the_forces_check_out():
    structure = built(1, [1, 2, 3]).structure()
    lp = build_linear_program(structure, (None, None))
    good = solve_highs(structure)
    x_good = np.concatenate([np.stack([good.normal_forces.clip(0), good.friction_forces.clip(0),
                                       (-good.friction_forces).clip(0)], axis=1).ravel()])
    assert constraint_violation(lp, x_good) < 1e-6
    assert classify_clarabel(lp, structure.num_points, "AlmostSolved", x_good).verdict == STABLE
    assert classify_clarabel(lp, structure.num_points, "AlmostSolved", x_good * 0.5).verdict == TROUBLE
    for status in ("AlmostPrimalInfeasible", "MaxIterations", "NumericalError", "InsufficientProgress"):
        assert classify_clarabel(lp, structure.num_points, status, x_good).verdict == TROUBLE
    assert classify_clarabel(lp, structure.num_points, "PrimalInfeasible", None).verdict == UNSTABLE


def test_solver_trouble_is_counted_and_decided_by_highs(monkeypatch, caplog):
    from bridge.sim import simulator

    trouble = physics.StabilityResult(TROUBLE, "MaxIterations", None, solver="clarabel")
    monkeypatch.setattr(simulator, "solve_stability", lambda *a, **k: trouble)
    sim = BridgeSim(gap=1)
    sim.step(1)
    sim.step(2)
    result = sim.step(3)
    assert result.success  # HiGHS decided the no-robot check
    assert sim.stats["trouble"] == 2  # the release check and the no-robot check
    assert "solver trouble" in caplog.text


def test_solver_trouble_everywhere_raises_instead_of_calling_it_unstable(monkeypatch):
    from bridge.sim import simulator

    trouble = physics.StabilityResult(TROUBLE, "NumericalError", None)
    monkeypatch.setattr(simulator, "solve_stability", lambda *a, **k: trouble)
    monkeypatch.setattr(simulator, "solve_highs", lambda *a, **k: trouble)
    sim = built(1, [1, 2])
    with pytest.raises(physics.SolverTroubleError, match="no solver could decide"):
        sim.step(3)


def test_bad_backend_and_bad_holding_are_refused():
    structure = built(1, [1]).structure()
    with pytest.raises(ValueError, match="unknown stability backend 'gurobi'; allowed: clarabel, cvxpy"):
        solve_stability(structure, backend="gurobi")
    with pytest.raises(ValueError, match="holds block 5"):
        solve_clarabel(structure, (5, None))
    with pytest.raises(ValueError, match="two in all"):
        solve_clarabel(structure, (None,))


def test_cache_returns_the_same_verdicts_as_solving():
    rng = np.random.default_rng(7)
    cache = StabilityCache()
    for _ in range(60):
        gap = int(rng.integers(1, 8))
        seq_rng = np.random.default_rng(int(rng.integers(1 << 30)))
        cached, plain = BridgeSim(gap=gap, cache=cache), BridgeSim(gap=gap)
        while not plain.done:
            d = int(seq_rng.choice(np.flatnonzero(plain.valid_directions())))
            a, b = cached.step(d), plain.step(d)
            np.testing.assert_array_equal(a.features, b.features)
            assert a.done == b.done and a.success == b.success
    assert cache.hits > 0

"""How cost grows with the task: stability checks against blocks, SAC updates against grid size, forward RL's
transitions to solve against gap. The measurements of ``benchmarks/bench_scale.py``; their tables and figures are
:mod:`bridge.benchmarks.scaling_report`, and ``docs/results/scaling.md`` explains them.

A grid of size N gets ``max_blocks = N`` (15 is the task's default), so that a larger grid also allows larger
structures.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from bridge.agents.sac import SACAgent, SACConfig
from bridge.agents.training import ForwardTrainer, TrainConfig
from bridge.benchmarks.presets import CONF, preset
from bridge.envs import BridgeEnv, make_reward
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.experiment import make_agent, make_env_factory, task_settings
from bridge.sim import BridgeSim, StabilityCache, TaskSettings, solve_stability
from bridge.sim.observation import NUM_PLANES
from bridge.sim.physics import build_linear_program

PARTS = ("stability", "sac", "forward")
BLOCK_BIN = 5  # structures are binned by blocks 1–5, 6–10, ...
LARGE_STRUCTURE = 10  # blocks: from here on the solver's work, not its fixed overhead, dominates a check


def scaled_task(grid: int) -> TaskSettings:
    """The default task on a ``grid × grid`` lattice, with ``max_blocks = grid`` (15 on the default grid).

    Its ``gaps`` are only ``(1,)``, which fits every grid; the parts choose their gaps themselves.
    """
    return TaskSettings(grid_size=grid, max_blocks=grid, gaps=(1,))


def growth_exponent(x: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope of log y against log x: 1 is linear growth, 2 quadratic (NaN with < 2 points)."""
    if len(x) < 2:
        return math.nan
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


# ---------------------------------------------------------------------------------------- 1. stability
@dataclasses.dataclass(frozen=True)
class StabilityRow:
    """Stability checks of the structures of one grid with blocks in ``[low, high]``."""

    grid: int
    low: int
    high: int
    states: int
    mean_blocks: float
    mean_points: float
    mean_variables: float
    median_ms: float


def release_holding(sim: BridgeSim) -> tuple:
    """The holding of the next release check: the acting robot lets go, the other keeps its block."""
    holding = list(sim.holding)
    holding[sim.robot_to_act] = None
    return tuple(holding)


def surviving_states(sim: BridgeSim, rng: np.random.Generator, nodes: int) -> list[BridgeSim]:
    """States of a random depth-first walk over valid directions that survive their next release.

    Plain random play rarely gets past six blocks (almost every episode ends in an unstable release), so
    large structures would be missing. The walk plays uniformly random valid directions but backs up from a
    state that fails, so it reaches the deep states that some episode could reach. ``nodes`` bounds the
    number of :meth:`BridgeSim.step` calls.
    """
    def children(state):
        return iter(rng.permutation(np.flatnonzero(state.valid_directions())))

    stack, reached = [(sim, children(sim))], []
    while stack and nodes > 0:
        state, untried = stack[-1]
        direction = next(untried, None)
        if direction is None:
            stack.pop()
            continue
        child = state.copy()
        child.step(int(direction))
        nodes -= 1
        if child.done or not child.check_stability(release_holding(child)).stable:
            continue
        reached.append(child)
        stack.append((child, children(child)))
    return reached


def time_stability(grids: Sequence[int], walks: int, nodes: int, seed: int = 0, repeats: int = 3) -> list[StabilityRow]:
    """Time the stability solve of structures reached by random play, binned by their number of blocks.

    The walks use a verdict cache to play fast; the timed solve is :func:`solve_stability` on the
    simulator's own :meth:`BridgeSim.structure`, with the simulator's solver path and no cache. Each state
    is timed ``repeats`` times and keeps its fastest (the least disturbed by other processes).
    """
    rng, rows = np.random.default_rng(seed), []
    for grid in grids:
        settings, cache, samples = scaled_task(grid), StabilityCache(), []
        for _ in range(walks):
            start = BridgeSim(int(rng.integers(1, grid - 1)), settings, cache=cache)
            for sim in surviving_states(start, rng, nodes):
                structure, holding = sim.structure(), release_holding(sim)
                seconds = []
                for _ in range(repeats):
                    tic = time.perf_counter()
                    solve_stability(structure, holding, backend=settings.backend, solver=settings.solver)
                    seconds.append(time.perf_counter() - tic)
                variables = build_linear_program(structure, holding).c.shape[0]
                samples.append((structure.num_blocks, structure.num_points, variables, min(seconds)))
        rows += _stability_bins(grid, np.array(samples))
    return rows


def _stability_bins(grid: int, samples: np.ndarray) -> list[StabilityRow]:
    rows = []
    for low in range(1, int(samples[:, 0].max()) + 1, BLOCK_BIN):
        chosen = samples[(samples[:, 0] >= low) & (samples[:, 0] < low + BLOCK_BIN)]
        if len(chosen):
            rows.append(StabilityRow(grid, low, low + BLOCK_BIN - 1, len(chosen), *chosen[:, :3].mean(axis=0),
                                     1e3 * float(np.median(chosen[:, 3]))))
    return rows


# ---------------------------------------------------------------------------------------- 2. SAC update
@dataclasses.dataclass(frozen=True)
class SACRow:
    """One grid's SAC update time for the default agent preset."""

    grid: int
    parameters: int
    encoder_features: int
    ms_per_update: float
    env_steps_per_s: float


def random_play_data(grid: int, seed: int, envs: int = 16, steps: int = 64):
    """Transitions of masked random play on ``grid`` (flat), and the env steps per second it ran at."""
    env = BridgeEnv(batch_size=(envs,), settings=scaled_task(grid), seed=seed)
    tic = time.perf_counter()
    data = env.rollout(steps, MaskedRandomPolicy(seed), break_when_any_done=False)
    return data.reshape(-1), envs * steps / (time.perf_counter() - tic)


def time_sac(grids: Sequence[int], updates: int, agent: str = "fast", seed: int = 0) -> list[SACRow]:
    """ms per SAC update of the ``agent`` preset on each grid, on random-play replay data at its batch size.

    The measurement of ``benchmarks/bench_sac.py`` (whose ``time_updates`` is fixed to grid 15), but the median of
    single updates rather than their mean: on a shared machine one preempted update would skew a mean.
    """
    network, sac = preset(agent)
    rows = []
    for grid in grids:
        data, rate = random_play_data(grid, seed)
        torch.manual_seed(seed)
        cfg = SACConfig(**{**sac.__dict__, "buffer_capacity": data.numel(), "warmup": 1})
        learner = SACAgent(NUM_PLANES, grid + 1, network, cfg)
        learner.store(data)
        learner.update()  # first-call overheads out of the timing
        seconds = []
        for _ in range(updates):
            tic = time.perf_counter()
            learner.update()
            seconds.append(time.perf_counter() - tic)
        params = sum(p.numel() for group in (learner.loss.actor_network_params, learner.loss.qvalue_network_params)
                     for p in group.flatten_keys().values())
        side = grid + 1 - 2 * network.conv_layers
        channels = network.channels if network.conv_layers else NUM_PLANES
        rows.append(SACRow(grid, params, channels * side * side, 1e3 * float(np.median(seconds)), rate))
    return rows


# ---------------------------------------------------------------------------------------- 3. forward RL
@dataclasses.dataclass(frozen=True)
class ForwardRow:
    """One forward-RL training on a single gap, stopped by its greedy probe or its budget."""

    grid: int
    gap: int
    seed: int
    budget: int
    solved: bool
    transitions: int
    updates: int
    minutes: float

    @property
    def ms_per_transition(self) -> float:
        """Wall-clock per collected transition, its updates and probes included."""
        return 6e4 * self.minutes / self.transitions


def train_config(grid: int, gap: int, budget: int, seed: int, eval_every: int, threads: int):
    """``conf/train.yaml`` for one gap of a grid, composed as ``launch/train.py`` would be with overrides.

    The replay buffer is sized to the budget: it never overflows either way, and a 300 000-row buffer of
    grid-35 observations would need about 12 GB.
    """
    overrides = [f"sim.grid_size={grid}", f"sim.max_blocks={scaled_task(grid).max_blocks}", f"sim.gaps=[{gap}]",
                 f"seed={seed}", f"threads={threads}", f"train.total_frames={budget}", f"train.eval_every={eval_every}",
                 # A greedy policy on the report's layout builds one construction: one probe episode decides.
                 "train.eval_episodes=1", f"agent.sac.buffer_capacity={budget}"]
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        return compose("train", overrides=overrides)


@dataclasses.dataclass(frozen=True)
class ForwardTask:
    """One forward-RL training: a gap of a grid, with its transition budget."""

    grid: int
    gap: int
    budget: int


def transitions_to_solve(tasks: Sequence[ForwardTask], seeds: Sequence[int] = (0,), eval_every: int = 1000,
                         threads: int = 2) -> list[ForwardRow]:
    """Train forward RL on θ* for each task and seed until the greedy probe solves the gap.

    Built as ``launch/train.py`` builds it (``make_agent``, ``make_env_factory``, :class:`ForwardTrainer`),
    without tracking or checkpoints. "Solved" is the probe's stop (``train.stop_at_success``), checked every
    ``eval_every`` transitions and once more at the end of the budget, so the transitions are exact to that
    resolution.
    """
    rows = []
    for task in tasks:
        for seed in seeds:
            cfg = train_config(task.grid, task.gap, task.budget, seed, eval_every, threads)
            torch.set_num_threads(cfg.threads)
            torch.manual_seed(cfg.seed)
            agent, make_env, reward = make_agent(cfg), make_env_factory(cfg), make_reward(cfg.reward)
            trainer = ForwardTrainer(agent, lambda s: make_env(s, reward), TrainConfig(**cfg.train),
                                     task_settings(cfg.sim), seed=cfg.seed)
            tic = time.perf_counter()
            progress = trainer.run()
            rows.append(ForwardRow(task.grid, task.gap, seed, task.budget, progress.solved, progress.frames,
                                   agent.num_updates, (time.perf_counter() - tic) / 60))
            print(f"  grid {task.grid} gap {task.gap} seed {seed}: {outcome(rows[-1])}", flush=True)
    return rows


def outcome(row: ForwardRow) -> str:
    """A training's result in words: its transitions to solve, or its budget unsolved."""
    return f"{row.transitions} transitions" if row.solved else f"not solved within {row.budget}"


def parse_forward(specs: Sequence[str], budget: int) -> list[ForwardTask]:
    """``["15:1-7", "25:4,8,12@10000"]`` → the trainings they name; a spec without ``@`` gets ``budget``.

    Raises:
        ValueError: for a spec that is not ``GRID:GAPS[@BUDGET]`` with gaps as ``a-b`` ranges or comma lists, or
            a gap that does not fit the grid.
    """
    tasks = []
    for spec in specs:
        try:
            grid, rest = spec.split(":")
            gaps, _, own_budget = rest.partition("@")
            values = []
            for part in gaps.split(","):
                low, _, high = part.partition("-")
                values += range(int(low), int(high or low) + 1)
            grid, own_budget = int(grid), int(own_budget or budget)
        except ValueError:
            raise ValueError(f"--forward takes GRID:GAPS[@BUDGET] such as 15:1-7 or 25:4,8,12@10000; got {spec!r}") \
                from None
        tasks += [ForwardTask(grid, scaled_task(grid).check_gap(gap), own_budget) for gap in values]
    return tasks

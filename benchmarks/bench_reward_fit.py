"""Benchmark of one CNN reward fit: the straightforward per-subset path beside the deduplicated one, in one command.

    python benchmarks/bench_reward_fit.py                                   # 100 random-play pairs, reward_model=cnn
    python benchmarks/bench_reward_fit.py --log outputs/rlhf/<run>/preferences.jsonl   # a run's last 100 comparisons
    python benchmarks/bench_reward_fit.py --reward-model cnn_report --epochs 50         # the report's network (batch norm)
    python benchmarks/bench_reward_fit.py --noise    # and a third fit: the per-subset path, each batch's pairs sorted

Both fits are ``RewardTrainer.fit`` as a round calls it (``reward_model.trainer.epochs`` epochs over the last
``reward_model.trainer.buffer`` comparisons in batches of ``reward_model.trainer.batch_size``), from the same initialisation and
the same generator, once with ``dedupe=False`` (every mini-batch as two ``returns`` of its episodes) and once
with the default path (:class:`bridge.rlhf.step_table.StepTable`). It prints how many of the steps are
distinct, over the whole fit and per mini-batch, the seconds of each fit and their ratio, and how far apart
the two fits' parameters, losses and preference probabilities on the comparisons end up. The two paths add
the same terms in another order; over thousands of Adam steps such rounding differences grow (a ReLU crossed
at another step, a gradient near 0 that Adam scales up), and ``--noise`` shows how far the straightforward
path drifts from itself for a change as innocent: the pairs of every mini-batch in another order. Only the
ratio of one invocation compares: the machine may be shared.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from bridge.configs import task_settings
from bridge.experiment import ensemble_size, make_ensemble, make_reward_trainer
from bridge.rlhf.teachers import SyntheticTeacher
from bridge.rlhf.preferences import Comparison, EpisodeBatch, PreferenceLog
from bridge.rlhf.reward_models import CNNRewardModel
from bridge.rlhf.reward_training import RewardTrainer
from bridge.rlhf.step_table import StepTable
from bridge.sim import StabilityCache, play_random_episode
from bridge.sim.distribution import draw_episode
from bridge.sim.episode import Episode

CONF = Path(__file__).resolve().parents[1] / "conf"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reward-model", default="cnn", help="conf/reward_model/<name>.yaml (default cnn)")
    parser.add_argument("--log", type=Path, default=None,
                        help="a run's preferences.jsonl: fit on its last comparisons (default: random-play pairs)")
    parser.add_argument("--epochs", type=int, default=None, help="default: reward_model.trainer.epochs (1000)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", action="store_true",
                        help="also fit the per-subset path with each mini-batch's pairs in another order: how far "
                             "two equally valid fits drift apart by float rounding alone")
    parser.add_argument("overrides", nargs="*", help="more conf/rlhf.yaml overrides, e.g. reward_model.ensemble_size=3")
    return parser.parse_args(argv)


def random_comparisons(cfg, n: int, seed: int) -> list[Comparison]:
    """``n`` pairs of random-play episodes on the task's gaps, labelled by the θ* teacher."""
    settings, cache = task_settings(cfg.sim), StabilityCache()
    rng, teacher = np.random.default_rng(seed), SyntheticTeacher(gamma=cfg.rlhf.gamma)

    def episode() -> Episode:
        sim = draw_episode(int(rng.choice(settings.gaps)), settings, rng, cache)
        play_random_episode(sim, rng)
        return Episode.from_sim(sim)

    out = []
    for i in range(n):
        a, b = episode(), episode()
        out.append(Comparison(0, i, a, b, teacher.preference(a, b, rng), "synthetic", 0.0))
    return out


def duplication(trainer: RewardTrainer, comparisons: list[Comparison], gamma: float, epochs: int,
                batch_size: int, seed: int) -> tuple[int, int, float]:
    """Real steps of both sides, distinct ones, and the mean share of distinct steps in a mini-batch (of the
    first member's order, drawn as the fit draws it)."""
    member = trainer.ensemble.members[0]
    first, second = (EpisodeBatch.of([getattr(c, side) for c in comparisons], gamma, True)
                     for side in ("first", "second"))
    table = StepTable.of(first, second, member.step_index)
    n, rng = len(comparisons), np.random.default_rng(seed)
    sample = rng.integers(0, n, size=n) if trainer.bootstrap else np.arange(n)
    shares = []
    for _ in range(epochs):
        for index in np.array_split(sample[rng.permutation(n)], max(1, -(-n // batch_size))):
            index = torch.from_numpy(index)
            rows = torch.cat([row[index][mask[index]] for row, mask in zip(table.rows, table.masks)])
            shares.append(len(torch.unique(rows)) / len(rows))
    return table.steps, len(table.features), float(np.mean(shares))


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose("rlhf", overrides=[f"reward_model={args.reward_model}", f"seed={args.seed}", "device=cpu",
                                         *args.overrides])
    rl, fit = cfg.rlhf, cfg.reward_model.trainer
    if args.epochs is not None:
        fit.epochs = args.epochs
    epochs, size = fit.epochs, ensemble_size(cfg, instantiate(cfg.query))
    if args.log is not None:
        comparisons, source = PreferenceLog(args.log).latest(fit.buffer), str(args.log)
    else:
        comparisons, source = random_comparisons(cfg, fit.buffer, args.seed), "random play"
    ensemble = make_ensemble(cfg, size)
    if not isinstance(ensemble.members[0], CNNRewardModel):
        raise SystemExit(f"reward_model={args.reward_model} is not a CNN reward")
    steps, distinct, share = duplication(make_reward_trainer(cfg, ensemble), comparisons, rl.gamma, epochs,
                                         fit.batch_size, args.seed)
    print(f"{len(comparisons)} comparisons ({source}), reward_model={args.reward_model}, "
          f"{len(ensemble.members)} member(s), rows independent: {ensemble.members[0].rows_are_independent}")
    print(f"steps: {steps} real, {distinct} distinct ({1 - distinct / steps:.1%} duplicates); "
          f"per mini-batch of {fit.batch_size} pairs: {share:.1%} distinct on average")
    first, second = (EpisodeBatch.of([getattr(c, side) for c in comparisons], rl.gamma, True)
                     for side in ("first", "second"))
    batches = max(1, -(-len(comparisons) // fit.batch_size))
    runs = [("per-subset (dedupe=False)", False, False), ("deduplicated (default)", True, False)]
    if args.noise:
        runs.append(("per-subset, pairs sorted", False, True))
    fits = []
    for name, dedupe, sort in runs:
        fitted = make_ensemble(cfg, size)  # the same seeds: the same start
        rng = np.random.default_rng(args.seed)
        start = time.perf_counter()
        loss = make_reward_trainer(cfg, fitted).fit(comparisons, rl.gamma, SortedBatches(rng, batches) if sort else rng,
                                                    dedupe=dedupe)
        seconds = time.perf_counter() - start
        fits.append((seconds, loss, fitted, fitted.preference_probabilities(first, second)))
        print(f"  {name:<27} {seconds:7.2f} s per fit ({epochs} epochs), loss {loss:.6f}", flush=True)
    (old, old_loss, a, p_old) = fits[0]
    for (name, _, _), (seconds, loss, b, p) in zip(runs[1:], fits[1:]):
        gap = max(float((x - y).abs().max()) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
        print(f"{name} / per-subset = {seconds / old:.3f} of the time ({old / seconds:.2f}x faster); "
              f"max |Δ parameter| {gap:.2e}, |Δ loss| {abs(loss - old_loss):.2e}, "
              f"max |Δ P(first ≻ second)| {float((p - p_old).abs().max()):.2e}")


class SortedBatches:
    """A generator whose permutations have every mini-batch's part sorted: the fit sees the same batches, each
    with its pairs in another order, which changes its float sums and nothing else (``--noise``)."""

    def __init__(self, rng: np.random.Generator, batches: int):
        self.rng, self.batches = rng, batches

    def integers(self, *args, **kwargs):
        return self.rng.integers(*args, **kwargs)

    def permutation(self, n: int) -> np.ndarray:
        return np.concatenate([np.sort(part) for part in np.array_split(self.rng.permutation(n), self.batches)])

if __name__ == "__main__":
    main()

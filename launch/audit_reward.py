"""Is it the reward or the policy? An RLHF run's learned reward judged against the exact search.

    python launch/audit_reward.py outputs/rlhf/<name>                 # every layout, training and held-out
    python launch/audit_reward.py outputs/rlhf/<name> --part train --sampled 4
    python launch/audit_reward.py outputs/rlhf/<name> --refit first:300 reward_model.model.outcome=added

On every bridgeable layout of the run's gaps, the run's greedy policy plays once and the search rebuilds the
fewest-block bridge of the same layout; both are scored under the learned reward (the run's
``reward_model.pt``; for a run not finished, the reward and policy of its last checkpoint, which the title says) and
under θ*. Where the policy failed and the learned reward still scores its construction
at least as high as the bridge, the reward is what is wrong there; where it prefers the bridge, the policy did
not find it. Prints one line per layout, with how many episodes of the reward's labels were played on it (a
layout no label showed is one the reward was never taught), and those counts, and how many of each gap's
labelled episodes bridged it (none: the teacher was never shown a bridge of that gap). ``--sampled N`` also plays N
sampled episodes on every layout and counts the failures among them that the learned reward scores at least
as high as the bridge.

``--refit LABELS`` asks what another fit would have learned from the same labels: instead of the run's
``reward_model.pt``, a fresh reward of the run's reward model (with the ``key=value`` overrides that follow,
e.g. ``reward_model.model.outcome=added reward_model.trainer.epochs=333``) is fitted on those of the run's
``preferences.jsonl`` (``first:N``, ``last:N`` or ``all``) as ``reward_model.trainer`` says, and audited against the run's policy; the labels it did not see measure its accuracy.

``--new-policy`` asks what the reward (the run's, or the refit) teaches on its own: a new agent of the run's
``agent`` settings, seeded by ``--seed``, is trained on it with the schedule of the run's final training
(``final_train.*``; overrides such as ``final_train.total_episodes=2000`` change it), and that
policy is audited instead of the run's. A failure the run's policy shares with the new one is the reward's; one
the new policy does not repeat came from the policy's training.
"""

from __future__ import annotations

import argparse
import copy
import logging
import sys
import time
from pathlib import Path

import torch
from hydra.utils import instantiate

from bridge.tracking.run_folders import checkpoint_stage, run_config


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="a launch/rlhf.py run folder (outputs/rlhf/<name>); one not finished is audited at its last checkpoint")
    parser.add_argument("--part", choices=["train", "heldout", "all"], default="all",
                        help="the layouts training saw, those it never saw, or both")
    parser.add_argument("--sampled", type=int, default=0, metavar="N",
                        help="also play N sampled episodes on every layout: how many bridged, and the failures ranked against the bridge (default 0)")
    parser.add_argument("--refit", metavar="LABELS", type=label_selection, default=None,
                        help="first:N, last:N or all: audit a fresh reward fitted on these labels of the run")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="with --refit: settings of the fresh reward and its fit (the run's otherwise)")
    parser.add_argument("--new-policy", action="store_true",
                        help="train a new policy on the audited reward alone (the run's final training) and audit it")
    parser.add_argument("--seed", type=int, default=0, help="seed of the refit, the new policy and the sampled episodes")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_intermixed_args(argv)
    if args.overrides and args.refit is None and not args.new_policy:
        parser.error("key=value overrides change a refit or a new policy's training: add --refit first:N|last:N|all "
                     "or --new-policy")
    return args


def label_selection(text: str) -> tuple[str, int | None]:
    """``first:N``, ``last:N`` or ``all``."""
    if text == "all":
        return "all", None
    which, _, n = text.partition(":")
    if which not in ("first", "last") or not n.isdigit() or int(n) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected first:N, last:N or all (N ≥ 1)")
    return which, int(n)


def with_overrides(cfg, overrides: list[str]):
    """The run's config with ``key=value`` overrides (values read as YAML); a key it does not have is refused,
    except the settings added since runs were started."""
    import yaml
    from omegaconf import OmegaConf

    from bridge.experiment import ADDED_SETTINGS

    cfg = copy.deepcopy(cfg)  # the run's own config stays as it was
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            sys.exit(f"error: {item!r} is not key=value")
        absent = object()
        if OmegaConf.select(cfg, key, default=absent) is absent and key not in ADDED_SETTINGS:
            sys.exit(f"error: the run's config has no {key}")
        OmegaConf.update(cfg, key, yaml.safe_load(value), force_add=True)
    return cfg


def refit(cfg, comparisons: list, selection: tuple[str, int | None], seed: int):
    """A fresh reward fitted on the selected comparisons, and the accuracy on the others (ties left out)."""
    import numpy as np

    from bridge.experiment import ensemble_size, make_ensemble, make_reward_trainer
    from bridge.rlhf.preferences import EpisodeBatch

    which, n = selection
    if n is not None and n > len(comparisons):
        sys.exit(f"error: --refit {which}:{n}, but the run has {len(comparisons)} labels")
    if which == "all":
        seen, unseen = comparisons, []
    elif which == "first":
        seen, unseen = comparisons[:n], comparisons[n:]
    else:
        seen, unseen = comparisons[-n:], comparisons[:-n]
    ensemble = make_ensemble(cfg, ensemble_size(cfg, instantiate(cfg.query)))
    make_reward_trainer(cfg, ensemble).fit(seen, cfg.rlhf.gamma, np.random.default_rng(seed))
    decided = [c for c in unseen if c.label != 0.5]
    if not decided:
        return ensemble, seen, None
    first, second = (EpisodeBatch.of([getattr(c, side) for c in decided], cfg.rlhf.gamma, ensemble.needs_observations)
                     for side in ("first", "second"))
    accuracy = ensemble.preference_metrics(first, second, torch.tensor([c.label for c in decided]))["accuracy"]
    return ensemble, seen, (accuracy, len(decided))


def train_new_policy(cfg, reward, seed: int, report=print):
    """A new agent of ``cfg.agent`` trained on ``reward`` alone, as the run's final training would train it
    (``final_train``); returns it and its training's progress. ``report`` gets a line
    per probe."""
    from bridge.agents.training import ForwardTrainer
    from bridge.experiment import make_agent, make_env_factory, make_loop_config, task_settings
    from bridge.rlhf.loop_config import round_seed

    reward.eval()
    for parameter in reward.parameters():
        parameter.requires_grad_(False)
    torch.manual_seed(seed)
    agent = make_agent(cfg, device="cpu")
    make_env, start = make_env_factory(cfg), time.perf_counter()

    def probe(results, progress):
        report(f"  new policy, probe at {progress.frames} transitions ({(time.perf_counter() - start) / 60:.1f} min): "
               + " ".join(f"gap {g} {r.success_rate:.2f}" for g, r in results.items()))

    trainer = ForwardTrainer(agent, lambda s: make_env(s, reward), make_loop_config(cfg).final,
                             task_settings(cfg.sim), seed=round_seed(seed, cfg.schedule.rounds), on_evaluation=probe)
    return agent, trainer.run()


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    from bridge.agents.checkpoint import load_checkpoint
    from bridge.agents.evaluate import policy_logits
    from bridge.experiment import ensemble_size, make_agent, make_ensemble, task_settings
    from bridge.rlhf.audit import audit_reward, format_audit, labelled_layouts
    from bridge.rlhf.preferences import PreferenceLog
    from bridge.sim.distribution import PARTS

    torch.set_num_threads(args.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its buffer's INFO lines would interleave with the table
    run_dir = args.run_dir.resolve()
    try:
        cfg = run_config(run_dir)
    except FileNotFoundError as err:
        sys.exit(f"error: {err}")
    agent = make_agent(cfg, device="cpu")
    checkpoint = load_checkpoint(run_dir / "checkpoint", agent)
    finished = (run_dir / "reward_model.pt").is_file()
    if checkpoint is None:
        sys.exit(f"error: {run_dir} has no checkpoint: the run has not finished its first round")
    log = run_dir / "preferences.jsonl"
    comparisons = PreferenceLog(log).comparisons if log.is_file() else None
    if args.refit is None:
        ensemble = make_ensemble(cfg, ensemble_size(cfg, instantiate(cfg.query)))
        if finished:
            ensemble.load_state_dict(torch.load(run_dir / "reward_model.pt", map_location="cpu"))
            title = f"{run_dir.name}, its learned reward"
        else:  # a run still going (or killed): the reward and the policy of its last checkpoint
            ensemble.load_state_dict(checkpoint["ensemble"])
            title = f"{run_dir.name}, not finished: {checkpoint_stage(checkpoint['loop'], cfg.schedule.rounds)}"
        seen = comparisons
    else:
        if comparisons is None:
            sys.exit(f"error: {run_dir} has no preferences.jsonl: nothing to refit on")
        refit_cfg = with_overrides(cfg, args.overrides)
        ensemble, seen, accuracy = refit(refit_cfg, comparisons, args.refit, args.seed)
        title = (f"{run_dir.name}, a reward refitted on {len(seen)} of its labels ({':'.join(map(str, filter(None, args.refit)))}"
                 f"{', ' + ' '.join(args.overrides) if args.overrides else ''}), {refit_cfg.reward_model.trainer.epochs} epochs"
                 + (f"; accuracy on the {accuracy[1]} other decided labels {accuracy[0]:.2f}" if accuracy else ""))
    if args.new_policy:
        training_cfg = with_overrides(cfg, args.overrides)
        agent, progress = train_new_policy(training_cfg, ensemble, args.seed)
        how = "stopped by its probe" if progress.solved else "its whole budget"
        title += (f"; the policy a new agent (seed {args.seed}) learned from it alone: {progress.frames} transitions, "
                  f"{progress.episodes} episodes, {progress.seconds / 60:.1f} min, {how}")
    parts = PARTS if args.part == "all" else (args.part,)
    rows = audit_reward(policy_logits(agent.actor), ensemble, task_settings(cfg.sim), cfg.rlhf.gamma, parts=parts,
                        sampled=args.sampled, seed=args.seed,
                        labelled=None if seen is None else labelled_layouts(seen),
                        labelled_bridges=None if seen is None else labelled_layouts(seen, bridged=True))
    print(f"{title}:\n{format_audit(rows)}")


if __name__ == "__main__":
    main()

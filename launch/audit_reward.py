"""Is it the reward or the policy? A finished RLHF run's learned reward judged against the exact search.

    python launch/audit_reward.py outputs/rlhf/<name>                 # every layout, training and held-out
    python launch/audit_reward.py outputs/rlhf/<name> --part train

On every bridgeable layout of the run's gaps, the run's greedy policy plays once and the search rebuilds the
fewest-block bridge of the same layout; both are scored under the learned reward (the run's
``reward_model.pt``) and under θ*. Where the policy failed and the learned reward still scores its construction
at least as high as the bridge, the reward is what is wrong there; where it prefers the bridge, the policy did
not find it. Prints one line per layout and that count.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from evaluate import run_config  # launch/evaluate.py: the config a run folder was started with


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="a finished launch/rlhf.py run folder (outputs/rlhf/<name>)")
    parser.add_argument("--part", choices=["train", "heldout", "all"], default="all",
                        help="the layouts training saw, those it never saw, or both")
    parser.add_argument("--threads", type=int, default=1)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    from bridge.agents.checkpoint import load_checkpoint
    from bridge.agents.evaluate import policy_logits
    from bridge.experiment import make_agent, make_ensemble, task_settings
    from bridge.rlhf.audit import audit_reward, format_audit
    from bridge.sim.distribution import PARTS

    torch.set_num_threads(args.threads)
    run_dir = args.run_dir.resolve()
    try:
        cfg = run_config(run_dir)
    except FileNotFoundError as err:
        sys.exit(f"error: {err}")
    if not (run_dir / "reward_model.pt").is_file():
        sys.exit(f"error: {run_dir} has no reward_model.pt: the run has not finished (launch/rlhf.py writes it last)")
    agent = make_agent(cfg, device="cpu")
    load_checkpoint(run_dir / "checkpoint", agent)
    ensemble = make_ensemble(cfg, cfg.reward_model.ensemble_size)
    ensemble.load_state_dict(torch.load(run_dir / "reward_model.pt", map_location="cpu"))
    parts = PARTS if args.part == "all" else (args.part,)
    rows = audit_reward(policy_logits(agent.actor), ensemble, task_settings(cfg.sim), cfg.rlhf.gamma, parts=parts)
    print(f"{run_dir.name}:\n{format_audit(rows)}")


if __name__ == "__main__":
    main()

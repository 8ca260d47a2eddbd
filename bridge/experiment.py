"""From a composed Hydra config to the objects of a run: the top of the dependency graph.

Shared by the entry points in ``launch/`` so that each reads as a short, linear ``main``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from bridge.checks import ConfigError, check_preset
from bridge.configs import task_settings
from bridge.sim.observation import NUM_PLANES
from bridge.cluster import preemption
from bridge.tracking import MlflowRun, resolve_tracking_uri
from bridge.tracking.sweep import sweep_tags
from bridge.tracking.sweep_jobs import COSMETIC_KEYS as JOB_COSMETIC_KEYS
from bridge.tracking.sweep_jobs import job_run_name, sweep_parent, swept_values

if TYPE_CHECKING:
    from bridge.agents.sac import SACAgent
    from bridge.envs import BridgeEnv
    from bridge.rlhf.queries import QueryStrategy
    from bridge.rlhf.reward_models import RewardEnsemble
    from bridge.rlhf.reward_training import RewardTrainer

__all__ = ["task_settings", "make_agent", "make_env_factory", "ensemble_size", "make_ensemble",
           "make_reward_trainer", "make_loop_config", "make_pool", "make_tracker", "make_protocols", "final_evaluation",
           "summary_line", "log_pictures", "log_run_artifacts", "check_resumed_config", "config_tags"]


def make_agent(cfg: DictConfig, device: str | None = None) -> SACAgent:
    """The SAC agent of the chosen ``agent`` preset, on ``device`` (default: the config's ``device``)."""
    # Imported here so that the tracking helpers below load without torch and torchrl.
    from bridge.agents.networks import NetworkSpec
    from bridge.agents.sac import SACAgent, SACConfig

    network = NetworkSpec(**cfg.agent.network)
    return SACAgent(NUM_PLANES, task_settings(cfg.sim).grid_size + 1, network, SACConfig(**cfg.agent.sac),
                    device=device or cfg.get("device") or "cpu")


def make_env_factory(cfg: DictConfig) -> Callable[[int, object], BridgeEnv]:
    """``(seed, reward) -> BridgeEnv``: ``cfg.envs`` episodes of the task ``cfg.sim``, paid by ``reward``."""
    from bridge.envs import BridgeEnv

    settings = task_settings(cfg.sim)

    def make_env(seed: int, reward) -> BridgeEnv:
        return BridgeEnv(batch_size=(cfg.envs,), settings=settings, reward=reward, seed=seed)

    return make_env


def ensemble_size(cfg: DictConfig, query: QueryStrategy) -> int:
    """The number of reward models of ``cfg`` for ``query`` (:func:`bridge.rlhf.queries.ensemble_size`)."""
    from bridge.rlhf.queries import ensemble_size as size_for

    return size_for(cfg.reward_model.get("ensemble_size"), query)


def make_ensemble(cfg: DictConfig, size: int) -> RewardEnsemble:
    """``size`` reward models of the chosen ``reward_model``, each initialised from its own seed, on the config's
    device."""
    from hydra.utils import instantiate

    from bridge.devices import resolve_device
    from bridge.rlhf.reward_models import RewardEnsemble

    members = [instantiate(cfg.reward_model.model, seed=cfg.seed * 100 + i) for i in range(size)]
    return RewardEnsemble(members).to(resolve_device(cfg.get("device") or "cpu"))


def make_reward_trainer(cfg: DictConfig, ensemble: RewardEnsemble) -> RewardTrainer:
    """The trainer of ``ensemble`` under ``reward_model.trainer`` (the one place reward training is set)."""
    from bridge.rlhf.reward_training import RewardTrainer, RewardTraining

    return RewardTrainer(ensemble, RewardTraining(**cfg.reward_model.trainer))


def make_loop_config(cfg: DictConfig):
    """The loop's :class:`~bridge.rlhf.loop.RLHFConfig` from ``rlhf`` and the final training's ``final_train``."""
    from bridge.agents.training import TrainConfig
    from bridge.rlhf.loop_config import RLHFConfig

    return RLHFConfig(**cfg.rlhf, final=TrainConfig(**cfg.final_train))


def make_pool(cfg: DictConfig, settings, run_dir: Path) -> list:
    """The reward-only run's pool of episodes (:func:`bridge.rlhf.pool.recorded_pool`): recorded in ``run_dir``,
    else seed ``cfg.seed``'s from the disk cache, made there from random play and the sampled episodes of
    ``cfg.agent`` trained on θ* to each of ``pool.policy_frames`` (once per machine)."""
    from omegaconf import OmegaConf

    from bridge.agents.evaluate import policy_logits
    from bridge.agents.training import ForwardTrainer, TrainConfig
    from bridge.envs import make_reward
    from bridge.rlhf.pool import PoolSettings, policy_snapshots, recorded_pool

    pool, make_env, theta = PoolSettings(**cfg.pool), make_env_factory(cfg), make_reward("linear")
    agent_key = f"{OmegaConf.to_yaml(OmegaConf.to_container(cfg.agent, resolve=True))}envs {cfg.envs}"

    def train(agent, frames: int, seed: int) -> None:  # whole collector batches: the budget rounded up to 64
        schedule = TrainConfig(total_frames=-(-frames // 64) * 64, eval_every=0, checkpoint_every=10**9,
                               stop_at_success=None)
        ForwardTrainer(agent, lambda s: make_env(s, theta), schedule, settings, seed=seed).run(evaluate_at_end=False)

    def policies() -> list:
        out = []
        for state in policy_snapshots(settings, pool, agent_key, lambda: make_agent(cfg), train):
            agent = make_agent(cfg)
            agent.actor.load_state_dict(state)
            out.append(policy_logits(agent.actor))
        return out

    return recorded_pool(settings, pool, cfg.seed, run_dir, policies, agent_key)


# Overrides that change where or how visibly a run goes, not what it computes: left out of the ``overrides`` tag.
COSMETIC_KEYS = ("seed",) + JOB_COSMETIC_KEYS


def config_tags(cfg: DictConfig, entry_point: str) -> dict[str, str]:
    """Tags for every config group choice, the seed, the entry point and the other overrides.

    ``overrides`` holds the command-line overrides that are neither a group choice (those are the
    ``choice.*`` tags) nor cosmetic (:data:`COSMETIC_KEYS`), sorted: runs that differ only in their seed
    have the same tags but the seed, which is how ``launch/report.py`` groups them. Each of those overrides
    is also a tag of its own (``sim.friction`` → ``0.5``; a deleted key ``~k`` → ``(deleted)``), so that the
    runs table filters and groups by what a sweep varied.
    """
    from bridge.tracking.describe import override_tags

    runtime = HydraConfig.get().runtime
    # A group selected into another package ("eval@final_eval.report") is tagged by that package.
    choices = {f"choice.{k.split('@', 1)[-1]}": str(v) for k, v in runtime.choices.items() if not k.startswith("hydra")}
    overrides = sorted(o for o in HydraConfig.get().overrides.task if not _is_group_or_cosmetic(o, runtime.choices))
    tags = {**choices, "seed": str(cfg.seed), "entry_point": entry_point, "overrides": " ".join(overrides)}
    return {**override_tags(overrides, reserved=tags), **tags}


def _is_group_or_cosmetic(override: str, choices) -> bool:
    selection = override.split("=", 1)[0].lstrip("+~")
    key = selection.split("@", 1)[0]
    return selection in choices or key in choices or key.split(".", 1)[0] in COSMETIC_KEYS


def make_tracker(cfg: DictConfig, run_dir: Path, entry_point: str) -> MlflowRun:
    """The job's MLflow run (continued if ``run_dir`` already has one; a sweep's job is its parent's child).

    Besides the config's tags, the run gets MLflow's source tags (the script, the commit and whether the tree
    was dirty, the user), system metrics, and a description: what was run, to which
    :func:`final_evaluation` adds the result. A continued run keeps the description it has until then. From
    here on a SIGTERM interrupts the job as Ctrl-C does (:func:`bridge.cluster.preemption.interrupt_on_sigterm`,
    outside Slurm), so that a killed job's run is closed as KILLED.
    """
    from omegaconf import OmegaConf

    from bridge.tracking.describe import configuration_summary, machine_tags, source_tags
    from bridge.tracking.mlflow_run import NOTE_TAG

    check_preset(cfg, entry_point)
    parent, sweep_store, swept = sweep_parent()
    tags = {**config_tags(cfg, entry_point), **sweep_tags(parent), **source_tags(entry_point), **machine_tags()}
    # No override is no tag at all, rather than a tag without a value (the reports read a missing one as "").
    written = {k: v for k, v in tags.items() if not (k == "overrides" and not v)}
    # Resolved once, here: a sweep's job goes to its parent's store, whatever the process's environment says by now.
    tracking_uri = sweep_store or resolve_tracking_uri(cfg.mlflow.tracking_uri)
    values = swept_values(HydraConfig.get().overrides.task, swept)
    suite = OmegaConf.select(cfg, "suite.name")  # a tier of the benchmark suite is part of every run's name
    if suite and not any(v.partition("=")[0].lstrip("+") == "suite" for v in values):
        values = [f"suite={suite}", *values]
    tracker = MlflowRun(cfg.mlflow.experiment, run_dir, tracking_uri, run_name=job_run_name(cfg.name, values),
                        tags=written, parent_run_id=parent, system_metrics=True)
    tracker.summary = configuration_summary(entry_point, tags, OmegaConf.to_container(cfg, resolve=True))
    existing = tracker.client.get_run(tracker.run_id).data.tags if tracker.resumed else {}
    if "overrides" in existing and not existing["overrides"]:
        tracker.client.delete_tag(tracker.run_id, "overrides")  # written empty before this version
    if NOTE_TAG not in existing:
        tracker.describe("The run is in progress; its result is added when it finishes.")
    # Each group choice also as a short parameter (query=disagreement): parallel coordinates and the runs table's
    # columns offer parameters, not tags, and a class path (query._target_) reads "bridge.rlh…" there.
    tracker.log_params({k[len("choice."):]: v for k, v in tags.items() if k.startswith("choice.")})
    preemption.interrupt_on_sigterm()
    return tracker


def log_pictures(results: dict, tracker: MlflowRun | None, folder: Path, prefix: str = "greedy",
                 failures: bool = False, artifact_path: str = "constructions") -> None:
    """A PNG and a GIF of one construction per gap (``results``: gap → GapEvaluation) in ``folder``, and as
    artifacts under ``artifact_path`` (unless ``tracker`` is ``None``).

    With ``failures``, also a PNG and a GIF of one failed episode per gap (a person wants to see how it fails).
    """
    from bridge.sim.render import render_episode, render_structure
    from bridge.sim.towers import starts_with_a_tower

    folder.mkdir(parents=True, exist_ok=True)
    for gap, result in results.items():
        shown = [("", result.example)] + ([("_failure", result.failure)] if failures else [])
        for suffix, sim in shown:
            if sim is None:
                continue
            name = f"{prefix}{suffix}_gap{gap}"
            # "friction", not μ: μ is also the name of a preference label (docs/algorithm.md).
            tower = ", tower first" if sim.success and starts_with_a_tower(sim) else ""
            render_structure(sim, folder / f"{name}.png", title=f"{prefix}{suffix.replace('_', ' ')}, gap {gap}, "
                                                                 f"friction {sim.friction:g}{tower}")
            render_episode(sim, folder / f"{name}.gif")
    if tracker is not None:
        tracker.log_artifact(folder, artifact_path)


def make_protocols(cfg: DictConfig) -> dict:
    """The evaluation protocols of ``cfg.final_eval`` (name → protocol), in the order configured; one set to null
    (``final_eval.heldout=null``, as the report's tier sets a preset's held-out protocols) is off."""
    from hydra.utils import instantiate

    return {name: instantiate(spec) for name, spec in (cfg.get("final_eval") or {}).items() if spec is not None}


def final_evaluation(actor, protocols: Mapping, settings, seed: int, gamma: float, tracker: MlflowRun,
                     folder: Path, step: int) -> dict:
    """Run every protocol on the finished policy: metrics, a table in the terminal and in MLflow
    (``results/<protocol>.json``, with a bar chart of success per gap), pictures of each gap, and the
    result in the run's description.

    Returns:
        protocol name → its results (condition → gap → GapEvaluation).
    """
    from bridge.agents.evaluate import policy_logits
    from bridge.agents.eval_protocols import format_results, protocol_metrics
    from bridge.tracking.describe import result_summary
    from bridge.tracking.results import log_evaluation, log_success_by_gap, summary_metrics

    everything = {}
    for name, protocol in protocols.items():
        results = protocol.run(policy_logits(actor), settings, seed, gamma)
        tracker.log_metrics(protocol_metrics(name, results, protocol.gap_groups), step=step)
        print(format_results(name, results, protocol.gap_groups))
        log_evaluation(tracker, name, results, folder, greedy=protocol.greedy)
        log_success_by_gap(tracker, name, results)
        for condition, per_gap in results.items():
            log_pictures(per_gap, tracker, folder, prefix="_".join(filter(None, (name, condition))), failures=True)
        everything[name] = results
    tracker.log_metrics(summary_metrics(everything, tracker.latest), step=step)
    tracker.describe(result_summary(everything, tracker.latest))
    return everything


def summary_line(results: Mapping) -> str:
    """One line of a run's final figures: success per gap and mean return under θ* for each protocol."""
    parts = []
    for name, by_condition in results.items():
        for condition, per_gap in by_condition.items():
            label = " ".join(filter(None, (name, condition)))
            mean = sum(r.mean_return for r in per_gap.values()) / max(len(per_gap), 1)
            parts.append(f"{label}: success per gap {' '.join(f'{g}:{r.success_rate:.2f}' for g, r in per_gap.items())}"
                         f", mean return under θ* {mean:.2f}")
    return "; ".join(parts) or "no evaluation protocol (final_eval is empty)"


def log_run_artifacts(tracker: MlflowRun, run_dir: Path, files: Mapping[str, str] | None = None) -> None:
    """The run's last checkpoint, its resolved config and ``files`` (name in ``run_dir`` → artifact folder)."""
    run_dir = Path(run_dir)
    for name, folder in {**(files or {}), "checkpoint/checkpoint.pt": "checkpoint", ".hydra": "config"}.items():
        if (run_dir / name).exists():
            tracker.log_artifact(run_dir / name, folder)


# Settings a resumed run may change: display, threads, the device, how long forward RL goes on, how often to
# checkpoint, how many episodes the RLHF final training's probe plays and how long it waits on a plateau, whether
# and on how many tasks the exact judge measures the reward (rlhf.judge, rlhf.judge_tasks: a measurement only; a run
# started before those keys existed goes on, with the current values), and the preset's guard on its entry point
# (a run started before a preset had one goes on).
RESUMABLE_CHANGES = ("progress", "threads", "device", "mlflow.", "report_row", "entry_point", "train.total_frames", "train.total_episodes",
                     "train.stop_at_success", "train.patience", "train.eval_every", "train.checkpoint_every",
                     "rlhf.checkpoint_every", "final_train.eval_episodes", "final_train.patience", "rlhf.judge")
# Settings added after runs were started, with the value those runs had without the key: such a run goes on.
ADDED_SETTINGS = {"reward_model.model.outcome": "joined", "reward_model.trainer.outcome_lr": "None",
                  "reward_model.trainer.init": "continue", "rlhf.final_policy": "continue",
                  "feedback.wait_seconds": "None", "rlhf.exploration_bonus": "0.0", "rlhf.exploration_decay": "0.0001"}
RUN_CONFIG = "run_config.yaml"


def check_resumed_config(cfg: DictConfig, run_dir: Path) -> None:
    """Refuse to continue a run folder with other settings than those it was started with.

    A start with no checkpoint yet (re)writes the resolved config to ``run_dir/run_config.yaml``; a rerun that
    would continue from a checkpoint compares against it.

    A folder whose run was refused or failed before its first checkpoint, rerun with other settings, starts a new
    MLflow run (the old one keeps its settings and its FAILED status): a run's parameters always say what it ran.

    Raises:
        ConfigError: naming the keys that differ, when a rerun would silently mix two configurations.
    """
    from omegaconf import OmegaConf

    from bridge.tracking import flatten_config

    current = flatten_config(OmegaConf.to_container(cfg, resolve=True))
    path = Path(run_dir) / RUN_CONFIG
    checkpoint = Path(run_dir) / "checkpoint"
    if not path.exists() or not (checkpoint.exists() or checkpoint.with_name("checkpoint.old").exists()):
        from bridge.tracking.mlflow_run import RUN_ID_FILE

        if path.exists() and {k: str(v) for k, v in OmegaConf.to_container(OmegaConf.load(path)).items()} != current:
            (Path(run_dir) / RUN_ID_FILE).unlink(missing_ok=True)  # nothing trained yet: a new run, new settings
        path.parent.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(OmegaConf.create(current), path)
        return
    started = {k: str(v) for k, v in OmegaConf.to_container(OmegaConf.load(path)).items()}
    for key, value in ADDED_SETTINGS.items():
        if key not in started and key in current:
            started[key] = value
    changed = sorted(k for k in set(started) | set(current)
                     if started.get(k) != current.get(k) and not k.startswith(RESUMABLE_CHANGES))
    if changed:
        details = ", ".join(f"{k}: {started.get(k)} → {current.get(k)}" for k in changed[:8])
        raise ConfigError("name", cfg.get("name", Path(run_dir).name),
                          f"{run_dir} was started with other settings ({details}{', …' if len(changed) > 8 else ''})"
                          f"; rerunning continues a run, so pass another name=... for a new run, or delete that folder")

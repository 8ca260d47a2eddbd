"""What a sweep's job knows of its sweep: the parent run, the store, the keys the sweep varies, a folder of its own.

The sweep callback (:class:`bridge.tracking.sweep.MlflowSweepCallback`) writes ``sweep.json`` into the sweep
folder when the sweep starts (and ``mlflow_run_id``, the parent's id); each job reads it back with
:func:`sweep_parent`. A job's folder is ``<sweep dir>/<name>-<key>``, where the key
(``${sweep_job_key:${hydra:overrides.task}}`` in ``hydra.sweep.subdir``) is a short hash of the job's own
overrides: two jobs that differ in any setting that changes what they compute never share a folder, whichever key
the sweep varies, and rerunning the same sweep command finds each job's folder again.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from omegaconf import OmegaConf

SWEEP_FILE = "sweep.json"
PARENT_RUN_ID_FILE = "mlflow_run_id"
# Overrides that change where or how visibly a job runs, not what it computes: left out of the folder key, so that
# a sweep rerun with another thread count or without progress bars finds its folders again.
COSMETIC_KEYS = ("name", "progress", "threads", "device", "resume", "mlflow")


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _cosmetic(key: str) -> bool:
    return key.split(".", 1)[0] in COSMETIC_KEYS


def job_key(overrides: Iterable[str]) -> str:
    """A short, stable hash of a job's overrides (the cosmetic ones left out): the end of its folder's name."""
    kept = sorted(str(o) for o in overrides if not _cosmetic(_key(str(o))))
    return hashlib.sha1("\n".join(kept).encode()).hexdigest()[:8]


def register_resolvers() -> None:
    """Register ``${sweep_job_key:...}`` (:func:`job_key`) for the sweep folders of ``conf/``."""
    if not OmegaConf.has_resolver("sweep_job_key"):
        OmegaConf.register_new_resolver("sweep_job_key", lambda overrides: job_key(overrides or ()))


def swept_keys(overrides: Sequence[str], sweeper_params: Mapping[str, Any] | None = None) -> list[str]:
    """The keys a sweep varies: its command-line sweep overrides (``seed=0,1``, ``lr=range(...)``) and the
    sweeper's ``params`` of a preset, in the order given."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    keys = [o.get_key_element().lstrip("+~") for o in OverridesParser.create().parse_overrides(list(overrides))
            if o.is_sweep_override()]
    keys += [str(k) for k in (sweeper_params or {})]
    return list(dict.fromkeys(keys))


def write_sweep_file(sweep_dir: Path, tracking_uri: str, swept: Sequence[str]) -> None:
    """What every job of the sweep reads back (:func:`sweep_parent`)."""
    (Path(sweep_dir) / SWEEP_FILE).write_text(json.dumps({"tracking_uri": tracking_uri, "swept": list(swept)}))


def sweep_parent() -> tuple[str | None, str | None, list[str]]:
    """``(parent run id, tracking URI, swept keys)`` of the current Hydra job's sweep, as the sweep callback wrote
    them; ``(None, None, [])`` outside a sweep or without the callback (a sweep folder from before ``sweep.json``
    gives the parent alone: its jobs resolve their store themselves)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN:
        return None, None, []
    folder = Path(HydraConfig.get().sweep.dir)
    if not (folder / PARENT_RUN_ID_FILE).exists():
        return None, None, []
    info = json.loads((folder / SWEEP_FILE).read_text()) if (folder / SWEEP_FILE).exists() else {}
    return (folder / PARENT_RUN_ID_FILE).read_text().strip(), info.get("tracking_uri"), info.get("swept", [])


def swept_values(job_overrides: Sequence[str], swept: Sequence[str]) -> list[str]:
    """The job's own ``key=value`` of each swept key (``["feedback.mistake=0.1", "seed=1"]``), in the sweep's order."""
    by_key = {_key(o): o.lstrip("+~") for o in job_overrides}
    return [by_key[k] for k in swept if k in by_key]


def job_run_name(name: str, values: Sequence[str]) -> str:
    """A job's MLflow run name: the swept values first (the runs table cuts long names), then its ``name``."""
    pairs = [value.partition("=")[::2] for value in values]
    short = [key.rsplit(".", 1)[-1] for key, _ in pairs]
    if len(set(short)) < len(short):  # two swept keys end alike (agent.sac.lr, reward_model.model.lr): say them whole
        short = [key for key, _ in pairs]
    return " ".join([f"{k}={v}" for k, (_, v) in zip(short, pairs)] + [name])

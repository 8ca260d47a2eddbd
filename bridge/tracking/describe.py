"""What a run says about itself in MLflow: where it came from (source, commit, user) and a one-paragraph summary.

The provenance tags are MLflow's own (``mlflow.source.name``, ``mlflow.source.type``, ``mlflow.source.git.commit``,
``mlflow.source.git.branch``, ``mlflow.user``), which the UI shows in its Source and User columns, plus
``mlflow.source.git.dirty`` ("true" when the working tree had uncommitted changes). All of them are ``mlflow.*``
tags, which the reports leave out when they group runs into configurations (``bridge.tracking.runs``): two seeds
of one configuration stay one configuration when they ran at different commits.

The machine tags (``machine.cpu``, ``machine.cpu_capability``, ``machine.torch``, ``machine.gpu``) say what computed
the run: on these small networks the kernels torch picks for a CPU's instruction set sum floats in their own order,
and a run parts from the same run elsewhere at its first differently rounded action (docs/mlflow.md). The
reports leave them out of a configuration too. A resumed run's machine tags are those of its latest process.

The description (``mlflow.note.content``) is a configuration sentence set when the run starts and a result
sentence added by the final evaluation (:func:`result_summary`).
"""

from __future__ import annotations

import getpass
import math
import os
import platform
import re
import subprocess
from pathlib import Path
from typing import Collection, Mapping, Sequence

ROOT = Path(__file__).resolve().parents[2]  # the repository, when the package runs from a checkout
TAG_NAME = re.compile(r"[\w.\-/]+")
ENTRY_POINTS = {"rlhf": "RLHF from preferences", "train": "Forward RL (discrete SAC on a fixed reward)"}


def git_state(root: Path = ROOT) -> dict[str, str]:
    """``{"commit", "branch", "dirty"}`` of the checkout at ``root``; empty without git or a repository there
    (a pip-installed copy), or when git does not answer within 10 s."""
    if not (Path(root) / ".git").exists():
        return {}

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()

    try:
        state = {"commit": git("rev-parse", "HEAD"), "dirty": "true" if git("status", "--porcelain") else "false"}
        branch = git("rev-parse", "--abbrev-ref", "HEAD")
    except (OSError, subprocess.SubprocessError):
        return {}
    return {**state, "branch": branch} if branch and branch != "HEAD" else state


def _user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # a container's uid without a passwd entry
        return os.environ.get("USER", "unknown")


def source_tags(entry_point: str, root: Path = ROOT) -> dict[str, str]:
    """MLflow's source tags for a run of ``launch/<entry_point>.py``: the script, LOCAL, the commit, the user."""
    tags = {"mlflow.source.name": f"launch/{entry_point}.py", "mlflow.source.type": "LOCAL",
            "mlflow.user": _user()}
    git = git_state(root)
    if git:
        tags.update({"mlflow.source.git.commit": git["commit"], "mlflow.source.git.dirty": git["dirty"]})
        if "branch" in git:
            tags["mlflow.source.git.branch"] = git["branch"]
    return tags


MACHINE_TAGS = "machine."


def cpu_name(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name with its family and model numbers (Linux's ``/proc/cpuinfo``; two hosts that both say
    "AMD EPYC" can be different generations), else what :func:`platform.processor` says, else "unknown"."""
    try:
        fields = {}
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if not key.strip():
                break  # the first processor's block is enough
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        fields = {}
    name = fields.get("model name") or platform.processor() or "unknown"
    numbers = ", ".join(f"{k} {fields[k]}" for k in ("cpu family", "model") if fields.get(k))
    return f"{name} ({numbers})" if numbers else name


def machine_tags() -> dict[str, str]:
    """``machine.*`` tags of the process: its CPU, the instruction set of torch's CPU kernels, torch's version, and
    the GPU when torch sees one."""
    import torch

    tags = {f"{MACHINE_TAGS}cpu": cpu_name(), f"{MACHINE_TAGS}cpu_capability": torch.backends.cpu.get_cpu_capability(),
            f"{MACHINE_TAGS}torch": torch.__version__}
    if torch.cuda.is_available():
        tags[f"{MACHINE_TAGS}gpu"] = torch.cuda.get_device_name()
    return tags


def override_tags(overrides: Sequence[str], reserved: Collection[str] = ()) -> dict[str, str]:
    """Hydra ``key=value`` overrides as tags ``{key: value}`` (``~key`` → ``(deleted)``), for the keys that MLflow
    takes as tag names and that are not ``reserved`` (the run's other tags)."""
    tags = {}
    for override in overrides:
        key, _, value = override.partition("=")
        deleted = key.startswith("~")
        key = key.lstrip("+~")
        if TAG_NAME.fullmatch(key) and key not in reserved:
            tags[key] = "(deleted)" if deleted and not value else value
    return tags


def configuration_summary(entry_point: str, tags: Mapping[str, str], cfg: Mapping | None = None) -> str:
    """The description's first part: what was run, with which presets and overrides, at which commit.

    Args:
        entry_point: ``"rlhf"`` or ``"train"``.
        tags: the run's tags (``choice.*``, ``seed``, ``overrides``, the source tags).
        cfg: the resolved config, for the budget (``schedule.*`` queries and rounds, ``train.total_frames``).
    """
    choices = ", ".join(f"{k[len('choice.'):]} {v}" for k, v in sorted(tags.items())
                        if k.startswith("choice.") and v not in ("None", "null"))
    parts = [f"**{ENTRY_POINTS.get(entry_point, entry_point)}** (`launch/{entry_point}.py`), seed {tags.get('seed', '?')}"]
    if choices:
        parts.append(f"presets: {choices}")
    budget = _budget(cfg or {})
    if budget:
        parts.append(budget)
    parts.append(f"overrides: {tags['overrides']}" if tags.get("overrides") else "no other overrides")
    text = "; ".join(parts) + "."
    commit = tags.get("mlflow.source.git.commit")
    if commit:
        dirty = " with uncommitted changes" if tags.get("mlflow.source.git.dirty") == "true" else ""
        text += f" Code at commit `{commit[:10]}`{dirty}."
    return text


def _budget(cfg: Mapping) -> str:
    schedule, train = cfg.get("schedule") or {}, cfg.get("train") or {}
    if schedule.get("total_queries") is not None:
        return f"{schedule['total_queries']} queries over {schedule.get('rounds', '?')} rounds"
    if train.get("total_frames") is not None:
        return f"up to {train['total_frames']:,} transitions".replace(",", " ")
    return ""


def result_summary(results: Mapping, metrics: Mapping[str, float]) -> str:
    """The description's second part: each protocol's success per gap and return, and the learned reward.

    Args:
        results: protocol name → condition → gap → :class:`~bridge.agents.evaluate.GapEvaluation`.
        metrics: the run's latest metrics (``final/w_*``, ``final/cosine_theta``, ``final/queries``,
            ``final/plateaued``).
    """
    sentences = []
    for name, by_condition in results.items():
        for condition, per_gap in by_condition.items():
            if not per_gap:
                continue
            label = " ".join(filter(None, (name, condition)))
            success = ", ".join(f"{g}: {r.success_rate:.2f}" for g, r in per_gap.items())
            mean = sum(r.success_rate for r in per_gap.values()) / len(per_gap)
            returns = sum(r.mean_return for r in per_gap.values()) / len(per_gap)
            optima = [r.optimum for r in per_gap.values()]
            optimum = "" if any(math.isnan(o) for o in optima) else f" (optimum {sum(optima) / len(optima):.2f})"
            sentences.append(f"{label}: success per gap {success} (mean {mean:.2f}), "
                             f"mean return under θ* {returns:.2f}{optimum}")
    text = "**Result** — " + ("; ".join(sentences) if sentences else "no evaluation protocol was run") + "."
    weights = {k[len("final/w_"):]: v for k, v in metrics.items() if k.startswith("final/w_")}
    if weights:
        cosine = metrics.get("final/cosine_theta")
        queries = metrics.get("final/queries")
        text += (" Learned reward: " + ", ".join(f"{name} {v:.2f}" for name, v in weights.items())
                 + (f" (cosine with θ* {cosine:.3f})" if cosine is not None else "")
                 + (f", from {int(queries)} comparisons." if queries is not None else "."))
    if metrics.get("final/plateaued") == 1:
        text += (" The final training stopped on a plateau: its probe had not improved for `final_train.patience`"
                 " transitions.")
    return text + " Per-gap table: artifact `results/`."

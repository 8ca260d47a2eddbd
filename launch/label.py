"""Serve the labelling page for an RLHF run's queue of preference queries, until Ctrl-C.

    python launch/label.py run_dir=outputs/rlhf/<name>                  # this machine only
    python launch/label.py run_dir=outputs/rlhf/<name> host=0.0.0.0     # phones on the network (token in the URL)
    python launch/label.py run_dir=... port=8080 show_outcome=true show_gap=false
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from bridge.checks import check_before_work, refusing_bad_settings
from bridge.feedback.access import is_loopback
from bridge.feedback.server import serve

STORE = Path("feedback") / "queries.sqlite"  # inside the run's folder, where the RLHF loop queues its pairs


def store_path(run_dir: str | Path) -> Path:
    """The run's query store.

    Raises:
        FileNotFoundError: if the run has no store yet (wrong folder, or the loop has not queued anything).
    """
    path = Path(run_dir) / STORE
    if not path.is_file():
        raise FileNotFoundError(
            f"no query store at {path}: run_dir must be an RLHF run folder (e.g. outputs/rlhf/<name>) whose "
            f"loop has queued pairs for people to label (launch/rlhf.py feedback=human)"
        )
    return path


@hydra.main(version_base="1.3", config_path="../conf", config_name="label")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Check the run folder, print the page's URL and serve it."""
    if OmegaConf.is_missing(cfg, "run_dir"):
        sys.exit("error: name the RLHF run to label: python launch/label.py run_dir=outputs/rlhf/<name>")
    check_before_work(cfg, "label")
    try:
        path = store_path(cfg.run_dir)
    except FileNotFoundError as err:
        sys.exit(f"error: {err}")

    def announce(url: str) -> None:
        print(f"Labelling page for {cfg.run_dir}:\n\n    {url}\n", flush=True)
        if not is_loopback(cfg.host):
            print("If a phone cannot resolve that host name, try <that name>.local or this machine's address on "
                  "your network: the server answers to those, and refuses any other name.")
        print("Ctrl-C stops the server; every answer is already saved.", flush=True)

    try:
        serve(path, host=cfg.host, port=cfg.port, token=cfg.token, show_outcome=cfg.show_outcome,
              show_gap=cfg.show_gap, announce=announce)
    except (ValueError, OSError) as err:  # a short token on a public host, a port already in use
        sys.exit(f"error: {err}")


if __name__ == "__main__":
    main()

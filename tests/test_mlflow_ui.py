"""The MLflow UI as a researcher reads it: a tiny ``launch/rlhf.py`` run, then its page in a real ``mlflow server``.

The run goes into a temporary sqlite store; what it logged is checked through the client (description, source
and commit, per-override tags, tables, models, the preference dataset, system metrics), then a server started
here on that store is opened in Debian's headless Chromium (driven by Playwright, launched as in
``test_feedback_e2e.py``) at 1440 × 900, and the run's page must show its description, the evaluation table and
the coefficients picture.

Set ``BRIDGE_SCREENSHOTS=1`` to write the README's screenshots (``docs/mlflow_runs.png``, ``docs/mlflow_run.png``,
``docs/mlflow_results.png``, ``docs/mlflow_coefficients.png``); the run is then a little longer (4 rounds) and
a second run beside it fills the runs table.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from test_rlhf_launch import TINY

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOTS = os.environ.get("BRIDGE_SCREENSHOTS") == "1"
VIEWPORT = {"width": 1440, "height": 900}
# Headless and quiet: no GPU, no sandbox (CI runs as root), nothing fetched from the network.
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]
FEATURES = ("action", "closer", "success", "failure", "sides", "opposing")
pytestmark = pytest.mark.timeout(900)


def rlhf(store: Path, name: str, *overrides: str) -> subprocess.CompletedProcess:
    """A tiny ``launch/rlhf.py`` into ``store`` (system metrics sampled every second, so that even it has some)."""
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{store / 'mlflow.db'}", MLFLOW_DISABLE_TELEMETRY="true",
               MLFLOW_LOGGING_LEVEL="WARNING", MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL="1")
    longer = {"schedule.rounds": "4", "schedule.total_queries": "16"} if SCREENSHOTS else {}
    tiny = [o for o in TINY if o.split("=", 1)[0] not in longer] + [f"{k}={v}" for k, v in longer.items()]
    cmd = [sys.executable, str(ROOT / "launch" / "rlhf.py"), *tiny, f"hydra.run.dir={store / name}", f"name={name}",
           *overrides]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """``(folder, tracking URI, run id, launch output)`` of a finished tiny RLHF run with ``sim.friction=0.6``."""
    folder = tmp_path_factory.mktemp("mlflow_ui")
    if SCREENSHOTS:
        rlhf(folder, "friction-0.5", "sim.friction=0.5")
    out = rlhf(folder, "friction-0.6", "sim.friction=0.6")
    run_id = (folder / "friction-0.6" / "mlflow_run_id").read_text().strip()
    return folder, f"sqlite:///{folder / 'mlflow.db'}", run_id, out


def test_a_description_says_when_the_final_training_stopped_on_a_plateau():
    from bridge.tracking.describe import result_summary

    assert "stopped on a plateau" in result_summary({}, {"final/plateaued": 1.0})
    assert "plateau" not in result_summary({}, {"final/plateaued": 0.0})
    assert "plateau" not in result_summary({}, {})  # forward RL logs no such metric


def test_a_run_says_where_it_came_from_and_what_it_found(store):
    from mlflow.tracking import MlflowClient

    _, uri, run_id, out = store
    client = MlflowClient(tracking_uri=uri)
    run = client.get_run(run_id)
    tags = run.data.tags
    assert client.get_experiment(run.info.experiment_id).tags["mlflow.experimentKind"] == "custom_model_development"
    note = tags["mlflow.note.content"]
    assert note.startswith("**Result** — report: success per gap 1: ")  # the result first, above "Show more"
    assert "sim.friction=0.6" in note and "**RLHF from preferences** (`launch/rlhf.py`), seed 0" in note
    assert "Learned reward: action " in note and "cosine with θ*" in note
    assert tags["mlflow.source.name"] == "launch/rlhf.py" and tags["mlflow.source.type"] == "LOCAL"
    assert tags["mlflow.user"]
    if (ROOT / ".git").exists():
        assert len(tags["mlflow.source.git.commit"]) == 40 and tags["mlflow.source.git.dirty"] in ("true", "false")
    import torch

    # What computed it: two hosts' CPUs can round the same run differently.
    assert tags["machine.cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert tags["machine.torch"] == torch.__version__ and tags["machine.cpu"]
    # What was varied is a tag of its own, so the runs table filters and groups by it.
    assert tags["sim.friction"] == "0.6" and tags["choice.debug"] == "rlhf"  # +debug=rlhf is a group choice
    assert tags.get("schedule.rounds") == ("4" if SCREENSHOTS else None)  # only a key set on the command line
    (found,) = client.search_runs([run.info.experiment_id], "tags.`sim.friction` = '0.6'")
    assert found.info.run_id == run_id
    assert "(mlflow ui: http://127.0.0.1:5000/#/experiments/" in out.stdout
    assert "UserWarning" not in out.stderr and "Dim.AUTO" not in out.stderr


def test_results_are_tables_and_pictures_with_rounded_values(store):
    from mlflow.tracking import MlflowClient

    from bridge.tracking.mlflow_run import meaningful

    _, uri, run_id, _ = store
    client = MlflowClient(tracking_uri=uri)
    run = client.get_run(run_id)
    tables = {t["path"] for t in json.loads(run.data.tags["mlflow.loggedArtifacts"]) if t["type"] == "table"}
    assert tables == {"results/report.json", "results/sampled.json", "preferences/table.json"}
    report = client.load_table(run.info.experiment_id, "results/report.json", run_ids=[run_id])
    assert list(report.columns[:6]) == ["gap", "success", "95 % interval", "distinct", "return", "optimum"]
    assert sorted(report["gap"]) == [1, 2] and report["optimum"].notna().all()
    assert sum(float(v) for v in report["optimum"]) / len(report) == pytest.approx(run.data.metrics["final/optimum_mean"])
    assert "layouts left out" in report.columns and "final/excluded_layouts_gap1" not in run.data.metrics
    assert {"summary/success", "summary/return_share", "summary/cosine", "summary/labels"} <= set(run.data.metrics)
    assert run.data.params["query"] == "random" and run.data.params["reward_model"] == "linear"
    preferences = client.load_table(run.info.experiment_id, "preferences/table.json", run_ids=[run_id])
    assert len(preferences) == int(run.data.metrics["final/queries"])
    assert set(preferences["preferred"]) <= {"first preferred", "second preferred", "equally good"}
    pictures = [p for p in preferences["picture"] if p]
    assert pictures and all(p["type"] == "image" and p["filepath"].startswith("pairs/round") for p in pictures)
    artifacts = {a.path for folder in ("results", "charts", "pairs") for a in client.list_artifacts(run_id, folder)}
    assert {"results/report_success.png", "charts/coefficients.png"} <= artifacts
    assert {p["filepath"] for p in pictures} <= artifacts
    # Metrics carry at most 10 significant digits: what a mean or a ratio means, not its binary rounding error.
    assert all(v == meaningful(v) for v in run.data.metrics.values() if v == v)
    assert meaningful(29 / 5 - 1e-15) == 5.8 and meaningful(0.0014999999999645297) == 0.0015
    # The final evaluation is final/*; nothing logs it a second time under another name.
    assert not [k for k in run.data.metrics if k.startswith("eval/")]
    assert {k for k in run.data.metrics if k.startswith("system/")} >= {"system/cpu_utilization_percentage",
                                                                         "system/system_memory_usage_megabytes"}


def test_the_models_load_and_the_preferences_are_an_input_dataset(store):
    import mlflow.pytorch
    import torch
    from mlflow.tracking import MlflowClient

    from bridge.rlhf.preferences import PreferenceLog
    from bridge.tracking.models import example_transitions

    folder, uri, run_id, _ = store
    client = MlflowClient(tracking_uri=uri)
    run = client.get_run(run_id)
    ((dataset,),) = [[d.dataset for d in run.inputs.dataset_inputs]]
    assert dataset.name == "preferences" and json.loads(dataset.profile)["num_rows"] == run.data.metrics["final/queries"]
    assert run.inputs.dataset_inputs[0].tags[0].value == "training"
    models = {client.get_logged_model(o.model_id).name for o in run.outputs.model_outputs}
    assert models == {"policy", "reward_model"}
    os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = "false"
    mlflow.set_tracking_uri(uri)
    try:
        policy = mlflow.pytorch.load_model(f"runs:/{run_id}/policy")
        reward = mlflow.pytorch.load_model(f"runs:/{run_id}/reward_model")
    finally:
        mlflow.set_tracking_uri(None)
    observations = torch.zeros(3, 16, 16, 16)  # any batch size, not the example's
    assert policy(observations).shape == (3, 6)
    episode = PreferenceLog(folder / "friction-0.6" / "preferences.jsonl").comparisons[0].first
    rewards = reward(torch.from_numpy(example_transitions(episode, needs_observations=False)))
    w = torch.tensor([run.data.metrics[f"final/w_{f}"] for f in FEATURES])
    assert torch.allclose(rewards, torch.from_numpy(episode.features).float() @ w, atol=1e-4)


# ---------------------------------------------------------------------------------------------------- the browser
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(store):
    """``mlflow server`` on the store (its own process group, ended in any case): its address."""
    folder, uri, _, _ = store
    port = free_port()
    log = (folder / "server.log").open("w")
    process = subprocess.Popen(
        [str(Path(sys.executable).with_name("mlflow")), "server", "--backend-store-uri", uri,
         "--default-artifact-root", str(folder / "artifacts"), "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1"],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true"))
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180  # 15-40 s on a busy 2-core machine
        while True:
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
                    if response.status == 200:
                        break
            except OSError:
                pass
            if process.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"mlflow server did not start: {(folder / 'server.log').read_text()[-2000:]}")
            time.sleep(1)
        yield url
    finally:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        log.close()


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.skip("needs Debian's Chromium at /usr/bin/chromium (apt-get install -y chromium; .ci/run installs it)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="needs the playwright package (pip install -e '.[test]')")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=LAUNCH_ARGS, headless=True)
        yield browser
        browser.close()


def screenshot(page, name: str) -> None:
    if SCREENSHOTS:
        time.sleep(1)  # the last of the page's fade-ins
        page.screenshot(path=str(ROOT / "docs" / f"mlflow_{name}.png"))


def test_the_run_page_shows_its_description_results_table_and_coefficients(store, server, browser):
    from mlflow.tracking import MlflowClient

    _, uri, run_id, _ = store
    experiment = MlflowClient(tracking_uri=uri).get_run(run_id).info.experiment_id
    from playwright.sync_api import expect

    expect.set_options(timeout=60_000)  # a busy machine: the UI's first load takes a while
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.set_default_timeout(60_000)
    # An experiment opens on MLflow's GenAI overview until the sidebar's "Model training" is chosen (the
    # browser remembers it): the README says so.
    page.goto(f"{server}/#/experiments/{experiment}")
    expect(page.get_by_text("Send your first trace", exact=False).first).to_be_visible()
    page.get_by_role("button", name="Model training").click()
    expect(page.get_by_role("link", name="friction-0.6", exact=True)).to_be_visible()
    close = page.get_by_role("button", name="Close")  # the assistant's panel, which takes a third of the width
    if close.count():
        close.first.click()
    # What a sweep varied is a column of the runs table, beside the results.
    page.get_by_role("button", name="Columns").click()
    search = page.get_by_placeholder("Search columns")
    for name, which in (("final/success_mean", 0), ("final/return_mean", 0), ("sim.friction", -1)):  # -1: the tag
        search.fill(name)
        page.get_by_role("dialog").get_by_text(name, exact=True).nth(which).click()
    page.keyboard.press("Escape")
    page.get_by_role("button", name="Toggle sidebar").click()
    expect(page.get_by_role("columnheader", name="sim.friction").first).to_be_visible()
    expect(page.get_by_role("gridcell", name="0.6", exact=True).first).to_be_visible()
    screenshot(page, "runs")
    page.get_by_role("button", name="Toggle sidebar").click()

    page.get_by_role("link", name="friction-0.6", exact=True).click()
    description = page.get_by_text("RLHF from preferences", exact=True)
    expect(description).to_be_visible()
    show_more = page.get_by_text("Show more", exact=True)
    if show_more.count():
        show_more.first.click()
    expect(page.get_by_text("Result", exact=True)).to_be_visible()
    expect(page.get_by_text("preferences (", exact=False).first).to_be_visible()  # the dataset
    screenshot(page, "run")

    page.get_by_role("tab", name="Artifacts").click()
    page.get_by_text("results", exact=True).click()
    page.get_by_text("report.json", exact=True).click()
    expect(page.get_by_role("columnheader").first).to_have_text("gap")
    headers = [h.strip() for h in page.get_by_role("columnheader").all_inner_texts()]
    assert headers[:6] == ["gap", "success", "95 % interval", "distinct", "return", "optimum"]
    assert page.get_by_role("row").count() == 3  # the header and gaps 1, 2
    screenshot(page, "results")

    page.get_by_text("charts", exact=True).click()
    page.get_by_text("coefficients.png", exact=True).click()
    expect(page.get_by_text("charts/coefficients.png", exact=True)).to_be_visible()
    picture = page.locator("img[src^='blob:']").first
    expect(picture).to_be_visible()
    assert picture.evaluate("image => image.naturalWidth") == 750  # the chart drawn, not a broken image
    screenshot(page, "coefficients")


@pytest.fixture(scope="module")
def sweep(store):
    """``(experiment id, parent id, child ids)`` of a tiny two-seed sweep into the same store (its own experiment)."""
    from mlflow.tracking import MlflowClient

    folder, uri, _, _ = store
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING")
    cmd = [sys.executable, str(ROOT / "launch" / "rlhf.py"), "-m", *TINY, "seed=0,1",
           "mlflow.experiment=bridge-rlhf-sweep", f"hydra.sweep.dir={folder / 'sweep'}"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, cwd=folder)
    assert out.returncode == 0, out.stderr[-3000:]
    client = MlflowClient(tracking_uri=uri)
    parent = (folder / "sweep" / "mlflow_run_id").read_text().strip()
    experiment = client.get_run(parent).info.experiment_id
    children = [r.info.run_id for r in client.search_runs([experiment], order_by=["tags.seed ASC"],
                                                          filter_string=f"tags.mlflow.parentRunId = '{parent}'")]
    assert len(children) == 2
    return experiment, parent, children


def test_two_runs_compare_by_their_summary_and_a_sweep_parent_shows_its_mean_over_seeds(sweep, server, browser):
    from playwright.sync_api import expect

    experiment, parent, children = sweep
    expect.set_options(timeout=60_000)
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.set_default_timeout(60_000)
    runs = urllib.parse.quote(json.dumps(children))
    page.goto(f"{server}/#/compare-runs?runs={runs}&experiments={urllib.parse.quote(json.dumps([experiment]))}")
    # Both runs, named by their swept value, their group choices as short parameters, and their summary metrics.
    expect(page.get_by_text("seed=0 ", exact=False).first).to_be_visible()
    expect(page.get_by_text("seed=1 ", exact=False).first).to_be_visible()
    expect(page.get_by_role("rowheader", name="query", exact=True)).to_be_visible()
    grid = page.get_by_role("grid").first  # the metrics' names: a virtualised list, rendered as it scrolls
    expect(grid).to_be_visible()
    found = {}
    for top in range(0, 20_000, 300):
        grid.evaluate(f"g => {{ g.scrollTop = {top}; }}")
        page.wait_for_timeout(150)
        found.update((t, top) for t in page.get_by_role("link").all_inner_texts() if t.startswith("summary/"))
        if top > grid.evaluate("g => g.scrollHeight"):
            break
    assert {"summary/success", "summary/return_share", "summary/cosine", "summary/labels"} <= set(found), found
    screenshot(page, "compare")

    page.goto(f"{server}/#/experiments/{experiment}/runs/{parent}?workflowType=machine_learning")
    expect(page.get_by_text("mean ± standard error over seeds", exact=False).first).to_be_visible()
    expect(page.get_by_text("seed=0 ", exact=False).first).to_be_visible()  # its child runs
    for name in ("summary/success", "summary/success_se", "sweep.swept"):
        assert page.get_by_text(name, exact=True).count() >= 1, name
    screenshot(page, "sweep_parent")

"""`cnfctl ui` in a headless browser (Debian's chromium driven by playwright; `make browser`
installs both) on a store with two tiny sweeps: every link it prints, a run page and the compare
page show MLflow's model-training view (no GenAI sidebar, no assistant panel), the comparison
columns' headers are readable, the sweep parents come first sorted by the mean final eval
success, and the `cnfctl ui` terminal holds no traceback and none of the server's start-up noise."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import urllib.parse
from pathlib import Path

import pytest

from cnfctl import tracking

# one worker builds the store and the server for all of them (`make test`: --dist loadgroup),
# the worker that runs tests/test_ui.py, whose sweep is the store's first
pytestmark = [
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    pytest.mark.xdist_group("ui"),
]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - depends on the machine
    sync_playwright = None
if sync_playwright is None or not os.path.exists(CHROMIUM):
    pytest.skip(
        "needs playwright and Debian's chromium: run `make browser`", allow_module_level=True
    )

from conftest import CNFCTL, UI_TINY, run_command  # noqa: E402 - after the skip above
from test_ui import free_port  # noqa: E402

TINY = [*UI_TINY, "train.gif=false", "train.progress=false"]  # no rollout.gif: not looked at
#: Chromium's flags: headless, no network of its own (updates, sync, QUIC), a fresh profile.
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
#: Text only MLflow's GenAI side or its assistant shows.
GENAI = ("Judges", "Evaluation runs", "MLflow Assistant", "Ask a question")


def _env(tmp: Path) -> dict[str, str]:
    return {
        **os.environ,
        "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/mlflow.db",
        "PYTHONWARNINGS": "ignore",
    }


@pytest.fixture(scope="module")
def ui(tmp_path_factory: pytest.TempPathFactory, ui_sweep: dict):
    """Two tiny sweeps (exploration=gains over seeds 0,1: the session's, tests/conftest.py, in
    a copy of its store; cnf_ti and nn over seeds 0,1, run here), then `cnfctl ui` on them:
    (links printed, base URL, terminal file, store folder)."""
    tmp = tmp_path_factory.mktemp("browser")
    shutil.copy(ui_sweep["tmp"] / "mlflow.db", tmp / "mlflow.db")
    proc = run_command(
        [CNFCTL, "train", "policy=cnf_ti,nn", "seed=0,1", *TINY], tmp, _env(tmp), 600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    port = free_port()
    out = tmp / "ui.log"
    with open(out, "w") as log:
        proc = subprocess.Popen(
            [CNFCTL, "ui", f"tracking.uri=sqlite:///{tmp}/mlflow.db", f"port={port}"],
            cwd=tmp, env=_env(tmp), stdout=subprocess.PIPE, stderr=log, text=True,
        )  # fmt: skip
        try:
            lines = []
            while not (lines and lines[-1].startswith("  train: ")):
                line = proc.stdout.readline()
                assert line, f"cnfctl ui ended: {lines}"
                lines.append(line.rstrip("\n"))
            links = [re.search(r"http://\S+", ln).group(0) for ln in lines if "http://" in ln]
            yield {"links": links, "base": f"http://127.0.0.1:{port}", "log": out, "tmp": tmp}
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=60)


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):
    profile = tmp_path_factory.mktemp("chromium")  # pytest's temp folders, not left in /tmp
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=ARGS,
            headless=True, viewport={"width": 1600, "height": 900},
        )  # fmt: skip
        yield ctx
        ctx.close()


def visit(browser, url: str, wait_for: str) -> str:
    """The text of the page at ``url`` once ``wait_for`` shows on it."""
    page = browser.new_page()
    try:
        page.goto(url)
        page.get_by_text(wait_for, exact=False).first.wait_for(timeout=60_000)
        page.wait_for_timeout(1500)  # the rest of the page's requests
        return page.inner_text("body")
    finally:
        page.close()


def runs(tmp: Path) -> dict[str, dict]:
    tracking.configure(f"sqlite:///{tmp}/mlflow.db")
    found = tracking.search_runs("train", "")
    return {r.info.run_id: r for r in found}


def test_every_printed_link_opens_the_model_training_view(ui: dict, browser) -> None:
    assert len(ui["links"]) == 2  # the experiments' list, the runs table of `train`
    for url in ui["links"]:
        assert "workflowType=machine_learning" in url
        text = visit(browser, url, "train")
        assert "Welcome to MLflow" not in text and "Log traces" not in text, url
        assert not [w for w in GENAI if w in text], url


def test_a_run_page_and_the_compare_page_are_model_training(ui: dict, browser) -> None:
    found = runs(ui["tmp"])
    children = [r for r in found.values() if r.data.tags.get("cnfctl.role") == "run"]
    eid = children[0].info.experiment_id
    text = visit(browser, f"{ui['base']}/#/experiments/{eid}/runs/{children[0].info.run_id}",
                 "Model metrics")  # fmt: skip
    assert children[0].info.run_name in text
    assert not [w for w in GENAI if w in text]
    ids = json.dumps([c.info.run_id for c in children[:3]])
    query = urllib.parse.urlencode({"runs": ids, "experiments": json.dumps([eid])})
    text = visit(browser, f"{ui['base']}/#/compare-runs?{query}", "Comparing 3 Runs")
    assert not [w for w in GENAI if w in text]
    assert "group.exploration" in text  # the parameters, side by side


#: Each header of the runs table: its text, and whether it is cut (wider than its column).
HEADERS = """() => [...document.querySelectorAll('.ag-header-cell[col-id]')]
  .filter(c => c.innerText.trim()).map(c => {
    const text = c.innerText.trim();
    const els = [c, ...c.querySelectorAll('*')].filter(e => (e.innerText || '').trim() === text);
    const el = els[els.length - 1], r = document.createRange();
    r.selectNodeContents(el);
    const cut = el.scrollWidth > el.clientWidth + 1
      || r.getBoundingClientRect().right > c.getBoundingClientRect().right;
    return {text, cut}; })"""
#: The run ids of the table's rows, top to bottom.
ROWS = """() => [...document.querySelectorAll('.ag-center-cols-container .ag-row')]
  .sort((a, b) => a.getAttribute('row-index') - b.getAttribute('row-index'))
  .map(r => r.getAttribute('row-id'))"""


def test_the_runs_table_is_readable_and_sorted_by_the_sweep_mean(ui: dict, browser) -> None:
    page = browser.new_page()
    try:
        page.goto(ui["links"][-1])
        page.get_by_text("seeds_done").first.wait_for(timeout=60_000)
        page.wait_for_timeout(2000)
        headers = {h["text"]: h["cut"] for h in page.evaluate(HEADERS)}
        rows = page.evaluate(ROWS)
    finally:
        page.close()
    shown = [tracking.MEAN, tracking.STD, "seeds_done", tracking.FINAL_SUCCESS, "success_rate",
             "return_mean", "policy", "algo", "exploration", "seed"]  # fmt: skip
    for key in shown:
        assert headers.get(key) is False, (key, headers)  # shown, and not cut
    assert not any(headers.values()), headers  # no header is cut
    found = runs(ui["tmp"])
    parents = [r for r in found.values() if r.data.tags.get("cnfctl.role") == "sweep"]
    assert len(rows) == len(found) and set(rows[:2]) == {p.info.run_id for p in parents}
    means = [found[r].data.metrics[tracking.MEAN] for r in rows[:2]]
    assert means == sorted(means, reverse=True)  # best sweep first
    mixed = next(p for p in parents if "nn" in p.info.run_name)
    assert {f"{tracking.MEAN}/cnf_ti", f"{tracking.MEAN}/nn"} <= set(mixed.data.metrics)
    assert all(p.info.run_name.startswith("seeds 0,1 — ") for p in parents)


def test_the_ui_terminal_holds_no_traceback(ui: dict, browser) -> None:
    visit(browser, ui["links"][-1], "seeds_done")
    log = ui["log"].read_text()
    assert "Traceback" not in log and "presigned" not in log.lower(), log[-3000:]
    assert "INFO alembic" not in log and "Registry store URI" not in log, log[:3000]

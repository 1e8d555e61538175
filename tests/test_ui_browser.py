"""`cnfctl ui` in a headless browser at 1400×900 (Debian's chromium driven by playwright; `make
browser` installs both) on a store with two tiny sweeps (one configuration; `policy=cnf_ti,nn`):
every link it prints opens a runs view of the model-training side with cnfctl's columns (no GenAI
page, no assistant, no telemetry notice); the runs table's headers are readable and it is sorted
by the final eval success; no aggregate pools two policies and each names its policy; names are
at most 40 characters, what tells them apart first, and descriptions rounded; the chart view
leads with success and return and its legends name the policies (the seeds grouped by policy);
a run page and the compare page are model training; the `cnfctl ui` terminal holds no traceback
and none of the server's start-up noise."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import urllib.parse
from pathlib import Path
from typing import Any

import pytest

from cnfctl import tracking
from cnfctl.experiments.inspection.ui import LEADING_CHARTS, VIEW_COLUMNS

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
#: Text of MLflow's telemetry notice (its home page shows it until dismissed).
TELEMETRY = ("Information about UI telemetry", "MLflow collects usage data")
#: The viewport of every page (the issue's reading of the UI).
VIEWPORT = {"width": 1400, "height": 900}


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
            while not (lines and lines[-1] == "Ctrl-C stops it."):
                line = proc.stdout.readline()
                assert line, f"cnfctl ui ended: {lines}"
                lines.append(line.rstrip("\n"))
            links = [re.search(r"http://\S+", ln).group(0) for ln in lines if "http://" in ln]
            yield {"links": links, "lines": lines, "base": f"http://127.0.0.1:{port}",
                   "log": out, "tmp": tmp}  # fmt: skip
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=60)


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):
    profile = tmp_path_factory.mktemp("chromium")  # pytest's temp folders, not left in /tmp
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=ARGS,
            headless=True, viewport=VIEWPORT,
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


def _names(columns: tuple[str, ...]) -> list[str]:
    """The headers of the view's columns (``metrics.`x``` -> ``x``)."""
    return [c.split("`")[1] for c in columns]


def test_every_printed_link_opens_a_runs_view_with_cnfctls_columns(ui: dict, browser) -> None:
    """The runs table of `train` first, then its chart view; each a runs view of the model
    training side with the view's columns, no GenAI page, no telemetry notice; no link to
    MLflow's home (its GenAI welcome page) or to its experiments list (stock runs tables)."""
    assert [ln.split(": ", 1)[0].strip() for ln in ui["lines"] if "http://" in ln] == [
        "train",
        "train, charts",
    ]
    for url in ui["links"]:
        assert "/#/experiments/" in url and "/runs?" in url and "viewStateShareKey=cnfctl" in url
        assert "workflowType=machine_learning" in url
        text = visit(browser, url, tracking.SUCCESS)
        assert "Welcome to MLflow" not in text and "Log traces" not in text, url
        assert not [w for w in GENAI + TELEMETRY if w in text], url
    table = visit(browser, ui["links"][0], "seeds_done")
    assert all(name in table for name in _names(VIEW_COLUMNS)), table[:2000]


def test_a_run_page_and_the_compare_page_are_model_training(ui: dict, browser) -> None:
    found = runs(ui["tmp"])
    children = [r for r in found.values() if r.data.tags.get("cnfctl.role") == "run"]
    eid = children[0].info.experiment_id
    text = visit(browser, f"{ui['base']}/#/experiments/{eid}/runs/{children[0].info.run_id}",
                 "Model metrics")  # fmt: skip
    assert children[0].info.run_name in text
    assert "Final eval success" in text and not re.search(r"\d\.\d{4}", _description(text))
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
    const grid = c.closest('.ag-root-wrapper').getBoundingClientRect();
    return {text, cut, right: c.getBoundingClientRect().right, width: grid.right}; })"""
#: The run ids of the table's rows, top to bottom.
ROWS = """() => [...document.querySelectorAll('.ag-center-cols-container .ag-row')]
  .sort((a, b) => a.getAttribute('row-index') - b.getAttribute('row-index'))
  .map(r => r.getAttribute('row-id'))"""


def _description(text: str) -> str:
    """The description's part of a run page's text (between its heading and the metrics)."""
    start = text.find("Description")
    return text[start : text.find("Metrics", start)] if start >= 0 else ""


def test_the_runs_table_is_readable_and_sorted_by_the_final_eval_success(ui: dict, browser) -> None:
    page = browser.new_page()
    try:
        page.goto(ui["links"][0])
        page.get_by_text("seeds_done").first.wait_for(timeout=60_000)
        page.wait_for_timeout(2000)
        cells = page.evaluate(HEADERS)
        headers = {h["text"]: h["cut"] for h in cells}
        rows = page.evaluate(ROWS)
    finally:
        page.close()
    for key in _names(VIEW_COLUMNS):
        assert headers.get(key) is False, (key, headers)  # shown, and not cut
    assert not any(headers.values()), headers  # no header is cut
    assert all(h["right"] <= h["width"] for h in cells), cells  # within the table: no scrolling
    found = runs(ui["tmp"])
    assert len(rows) == len(found)
    values = [found[r].data.metrics.get(tracking.SUCCESS) for r in rows]
    shown = [v for v in values if v is not None]
    assert shown == sorted(shown, reverse=True) and values[: len(shown)] == shown  # best first
    # MLflow orders metric columns by name: each evaluation sits beside its training twin
    order = [h for h in headers if h.startswith(("return_", "success_"))]
    assert order == sorted(order)
    assert order.index(tracking.RETURN) + 1 == order.index(tracking.TRAIN_RETURN)
    assert order.index(tracking.SUCCESS) + 1 == order.index(tracking.HELDOUT)


def _aggregates(found: dict[str, Any]) -> list[Any]:
    """The runs that carry an aggregate (a mean over seeds)."""
    return [r for r in found.values() if tracking.STD in r.data.metrics]


def test_no_aggregate_pools_two_policies_and_every_one_names_its_policy(ui: dict) -> None:
    """The `policy=cnf_ti,nn seed=0,1` sweep: one aggregate run per policy, tagged with it and
    its learner, over the seeds of that policy only; its parent pools nothing (tagged with what
    its configurations share) and the one-configuration sweep's parent is its aggregate."""
    found = runs(ui["tmp"])
    seeds = [r for r in found.values() if r.data.tags.get("cnfctl.role") == "run"]
    for agg in _aggregates(found):
        tags = agg.data.tags
        assert tags["policy"] in ("cnf_ti", "nn") and tags["algo"] == "ppo", tags
        mine = [s for s in seeds if s.data.tags["cnfctl.label"] == tags.get("cnfctl.label")]
        if tags["cnfctl.role"] == "sweep":
            mine = [s for s in seeds if s.data.tags["mlflow.parentRunId"] == agg.info.run_id]
        assert {s.data.tags["policy"] for s in mine} == {tags["policy"]}
        finals = [s.data.metrics[tracking.SUCCESS] for s in mine]
        assert agg.data.metrics[tracking.SUCCESS] == pytest.approx(sum(finals) / len(finals))
        assert agg.data.metrics["seeds_done"] == len(mine) == 2
    mixed = next(r for r in found.values() if "cnfctl.varies" in r.data.tags)
    assert (
        mixed.data.tags["cnfctl.varies"] == "policy: cnf_ti, nn" and "policy" not in mixed.data.tags
    )
    assert mixed.data.tags["cnfctl.role"] == "sweep" and mixed.data.tags["algo"] == "ppo"
    assert not {tracking.SUCCESS, tracking.STD, tracking.HELDOUT} & set(mixed.data.metrics)
    assert not [k for k in mixed.data.metrics if "/" in k]  # no per-configuration keys either
    per_policy = [r for r in found.values() if r.data.tags.get("cnfctl.role") == "aggregate"]
    assert sorted(r.data.tags["policy"] for r in per_policy) == ["cnf_ti", "nn"]
    assert {r.data.tags["mlflow.parentRunId"] for r in per_policy} == {mixed.info.run_id}
    for run in (r for r in found.values() if r.data.tags.get("cnfctl.role") == "sweep"):
        assert run.data.tags["algo"] == "ppo"  # parents tagged with what they share


def test_names_are_short_with_what_tells_them_apart_first_and_rounded_notes(ui: dict) -> None:
    found = runs(ui["tmp"])
    for run in found.values():
        name, tags = run.info.run_name, run.data.tags
        assert len(name) <= 40, name
        policy = tags.get("policy") or tags["cnfctl.varies"].split(": ")[1].replace(", ", " | ")
        assert name.startswith(policy), name
        if tags["cnfctl.role"] == "run":
            assert f" s{tags['seed']} " in name[:25], name  # the seed within the visible part
        note = tags.get("mlflow.note.content", "")
        assert note.startswith(tags["cnfctl.title"]) and "Final eval success" in note, note
        assert not re.search(r"\d\.\d{3}", note), note  # values rounded
    names = [r.info.run_name for r in found.values() if r.data.tags["cnfctl.role"] != "run"]
    assert sorted(n.split(" · ")[0] for n in names if " · " in n) == ["cnf_ti", "cnf_ti | nn", "nn"]


#: The chart cards of the chart view, in order: each one's title and legend entries.
CARDS = """() => [...document.querySelectorAll('[data-testid="experiment-view-compare-runs-card"]')]
  .map(c => c.innerText.split('\\n').map(s => s.trim()).filter(s => s))"""


def test_the_chart_view_leads_with_success_and_return_grouped_by_policy(ui: dict, browser) -> None:
    """Its first section holds the success and return charts in that order; each legend lists
    one entry per policy (the mean and band of its seeds), no parent and no aggregate."""
    page = browser.new_page()
    try:
        page.goto(ui["links"][1])
        page.get_by_text("Success and return").first.wait_for(timeout=60_000)
        page.wait_for_timeout(3000)
        body = page.inner_text("body")
        cards = []
        for k in range(len(LEADING_CHARTS)):
            card = page.locator('[data-testid="experiment-view-compare-runs-card"]').nth(k)
            card.scroll_into_view_if_needed()
            page.wait_for_timeout(1500)
            lines = [s.strip() for s in card.inner_text().splitlines() if s.strip()]
            cards.append(lines)
    finally:
        page.close()
    assert "Group by: policy" in body
    assert [c[0] for c in cards] == list(LEADING_CHARTS), [c[:1] for c in cards]
    for lines in cards:
        key = lines[0]
        legend = [ln[: -len(f" ({key})")] for ln in lines[1:] if ln.endswith(f" ({key})")]
        assert sorted(legend) == ["cnf_ti", "nn"], lines


def test_the_ui_terminal_holds_no_traceback(ui: dict, browser) -> None:
    """Also what its help says: given as `port=N`, it is up within seconds ("about 5 s")."""
    assert "about 5 s" in ui["lines"][0] and ui["links"][0].startswith(ui["base"] + "/#/")
    up = next(ln for ln in ui["lines"] if ln.startswith("MLflow UI up after "))
    assert int(up.split()[4]) <= 30, up  # 5-10 s measured on 2 busy cores
    visit(browser, ui["links"][0], "seeds_done")
    log = ui["log"].read_text()
    assert "Traceback" not in log and "presigned" not in log.lower(), log[-3000:]
    assert "INFO alembic" not in log and "Registry store URI" not in log, log[:3000]

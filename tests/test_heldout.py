"""The precise final evaluation (cnfctl/learners/heldout.py, `cnfctl eval-heldout`): held-out
starts disjoint from every other set of starts, time-to-insert, re-evaluating committed runs; the
reference controllers (conf/references.yaml) as rows of `cnfctl eval-offsets` and its relative
start rule."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import run_command
from omegaconf import OmegaConf

from cnfctl.config import CONF_DIR, load_defaults
from cnfctl.envs.factory import make_env
from cnfctl.experiments.evaluation.references import load_reference
from cnfctl.learners.epochs import epoch_seed
from cnfctl.learners.heldout import heldout_seeds, rollout, summary, time_to_insert, wilson
from cnfctl.learners.search.loop import VALIDATION_SEED

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

REPO = Path(__file__).resolve().parent.parent
RUN = REPO / "results" / "runs" / "cnf_ti_ars" / "seed0"  # a committed finished run


def test_heldout_starts_are_disjoint_from_training_evaluation_validation_and_table_i():
    """The reset seeds of every set of starts, as the project draws them: training seeds are
    SeedSequence hashes of (seed * 1000 + env index, epoch) (PPO: env i < n_envs at each epoch;
    ARS: candidate episode index < 2 n_delta E at each update), the others consecutive ranges.
    The held-out range must meet none of them for the study's plan and well beyond it (seeds
    0-19, 64 env indices, 250 epochs or updates)."""
    train = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "train" / "default.yaml"))
    ars = load_defaults("algo/ars")["algo"]
    offsets = load_defaults("eval_offsets")
    held = set(heldout_seeds(train))
    assert len(held) == train["heldout_episodes"] >= 100
    evaluation = set(range(train["eval_seed"], train["eval_seed"] + train["eval_episodes"]))
    validation = set(range(VALIDATION_SEED, VALIDATION_SEED + 64))  # ARS epochs hold 32
    table_i = set(range(offsets["seed"], offsets["seed"] + offsets["trials"]))
    # PPO: n_envs = episodes_per_epoch (20); ARS: 2 n_delta E candidate episodes (32)
    indices = max(
        64, train["episodes_per_epoch"], 2 * ars["n_delta"] * ars["episodes_per_direction"]
    )
    lo, hi = min(held), max(held)
    hits = [
        (s, i, e)
        for s in range(20)
        for i in range(indices)
        for e in range(251)
        if lo <= epoch_seed(s, i, e) <= hi
    ]
    assert hits == [], f"training starts among the held-out seeds: {hits}"
    for name, other in (
        ("evaluation", evaluation),
        ("validation", validation),
        ("Table I", table_i),
    ):
        assert not held & other, f"held-out starts overlap the {name} starts"


def test_time_to_insert_is_the_first_step_of_the_final_stretch_inside_the_radius():
    rng = np.random.default_rng(0)
    for _ in range(200):
        d = list(rng.uniform(0.0, 0.02, size=int(rng.integers(1, 30))))
        t = time_to_insert(d, 0.01)
        if d[-1] >= 0.01:
            assert t is None
            continue
        assert all(x < 0.01 for x in d[t - 1 :])  # inside from step t on ...
        assert t == 1 or d[t - 2] >= 0.01  # ... and not from step t - 1


@pytest.mark.parametrize("run", ["cnf_ti_ars/seed0", "cnf_ti/seed0"])  # ARS's own batch; PPO
def test_lockstep_episodes_are_the_one_by_one_episodes(run):
    """The held-out evaluation steps its episodes in lockstep (one batched policy call per
    step); each is the episode :func:`rollout` gives from the same seed."""
    from cnfctl.learners.heldout import rollouts
    from cnfctl.learners.registry import algo_of, load_policy

    folder = REPO / "results" / "runs" / run
    model = load_policy(folder / "model.zip", algo_of(folder))
    envs = [make_env({"horizon": 80}) for _ in range(2)]
    try:
        seeds = [3_000_000, 3_000_001, 3_000_002]  # two in lockstep, then one
        one = [rollout(model, envs[0], s, 0.0) for s in seeds]
        many = rollouts(model, envs, seeds)
    finally:
        for env in envs:
            env.close()
    for a, b in zip(one, many, strict=True):
        assert a["success"] == b["success"] and a["time_to_insert"] == b["time_to_insert"]
        assert a["distance"] == pytest.approx(b["distance"], abs=1e-5)
        assert a["return"] == pytest.approx(b["return"], rel=1e-5)
        assert a["start_gap"] == b["start_gap"]


def test_summary_carries_the_wilson_interval_of_the_rate():
    eps = [{"success": i % 4 != 0} for i in range(100)]
    s = summary(eps)
    assert s["heldout_episodes"] == 100 and s["heldout_success_rate"] == 0.75
    assert s["heldout_ci95"] == [round(v, 4) for v in wilson(75, 100)]
    assert s["heldout_ci95"][0] < 0.75 < s["heldout_ci95"][1]


def cli(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/mlflow.db",
        "PYTHONWARNINGS": "ignore",
    }
    return run_command([sys.executable, "-m", "cnfctl.cli", *args], tmp, env, 300)


def test_eval_heldout_adds_the_keys_to_a_committed_run_and_keeps_the_others(tmp_path):
    runs = tmp_path / "runs" / "cnf_ti_ars" / "seed0"
    shutil.copytree(RUN, runs)
    # a run from before the held-out evaluation: its final.json without the keys
    before = {k: v for k, v in json.loads((runs / "final.json").read_text()).items()
              if not k.startswith("heldout_")}  # fmt: skip
    (runs / "final.json").write_text(json.dumps(before))
    args = ["eval-heldout", "runs_dir=runs", "train.heldout_episodes=3", "env.horizon=60"]
    args += ["train.eval_episodes=4"]  # the references' evaluation starts (conf/train: 20)
    proc = cli(tmp_path, *args, "out=h1", "controller=linear_best")
    assert proc.returncode == 0, proc.stderr
    after = json.loads((runs / "final.json").read_text())
    assert {k: after[k] for k in before} == before  # every other key unchanged
    assert after["heldout_episodes"] == 3 and after["heldout_success_rate"] in (0, 1 / 3, 2 / 3, 1)
    lo, hi = after["heldout_ci95"]
    assert 0.0 <= lo <= after["heldout_success_rate"] <= hi <= 1.0
    rows = (tmp_path / "h1" / "episodes.csv").read_text().splitlines()
    assert rows[0].split(",")[:4] == ["label", "run", "starts", "episode"]
    # the run's 3 held-out episodes from seeds 3000000.., the reference's 3 + 4 evaluation ones
    assert sum(r.startswith("cnf_ti_ars,") for r in rows) == 3
    assert sum(r.startswith("linear_best,reference,heldout") for r in rows) == 3
    assert sum(r.startswith("linear_best,reference,eval") for r in rows) == 4
    assert ",heldout,0,3000000," in rows[1]
    # a second call skips the run that has the keys: final.json stays byte for byte
    text = (runs / "final.json").read_text()
    again = cli(tmp_path, *args, "out=h2", "controller=scripted")
    assert again.returncode == 0, again.stderr
    assert (runs / "final.json").read_text() == text
    assert "cnf_ti_ars" not in (tmp_path / "h2" / "table.md").read_text()


@pytest.mark.parametrize(
    ("arg", "needle"),
    [
        ("train.heldout_episodes=0", "train.heldout_episodes=0 must be an integer >= 1"),
        ("controller=pid", "controller='pid' is no reference controller"),
        ("learned=false", "learned=false needs reference controllers"),
    ],
)
def test_eval_heldout_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, arg, needle):
    runs = tmp_path / "runs" / "cnf_ti_ars" / "seed0"
    shutil.copytree(RUN, runs)
    text = (runs / "final.json").read_text()
    proc = cli(tmp_path, "eval-heldout", "runs_dir=runs", "out=h", arg)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert (runs / "final.json").read_text() == text and not (tmp_path / "h").exists()


def episodes(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_references_insert_from_a_training_start_and_time_it():
    """Both references insert from seed 0 (docs/environment.md); the time-to-insert is where the
    distance enters the radius for good, and the scripted one is stateful per episode."""
    env = make_env({})
    try:
        for name in ("scripted", "linear_best"):
            ref = load_reference(name)
            first = rollout(ref, env, 0, 0.0)
            again = rollout(ref, env, 0, 0.0)  # reset_episode: the same episode again
            assert first["success"] and first == again
            assert 1 <= first["time_to_insert"] <= first["steps"] == 250
    finally:
        env.close()


def test_eval_offsets_rows_for_references_and_the_relative_start_rule(tmp_path):
    args = ["eval-offsets", "learned=false", "controller=[scripted,linear_best]",
            "offsets=[0.3]", "directions=[1]", "trials=2", "env.horizon=40"]  # fmt: skip
    paper = cli(tmp_path, *args, "out=paper")
    assert paper.returncode == 0, paper.stderr
    relative = cli(tmp_path, *args, "out=relative", "start_rule=relative")
    assert relative.returncode == 0, relative.stderr
    table = (tmp_path / "paper" / "table.md").read_text()
    assert "| scripted | reference | +z |" in table and "| linear_best | reference | +z |" in table
    assert "reference controllers (conf/references.yaml)" in table
    p, r = (
        episodes(tmp_path / "paper" / "episodes.csv"),
        episodes(tmp_path / "relative" / "episodes.csv"),
    )
    assert len(p) == len(r) == 4 and "time_to_insert" in p[0]
    for a, b in zip(p, r, strict=True):
        socket, peg = float(a["start_dz_socket"]), float(a["start_dz_peg"])
        # the paper's rule: the socket rises the full 0.30 m, the peg arm saturates below it
        assert socket == pytest.approx(0.30, abs=2e-3) and peg < 0.2
        # relative: the socket is lowered by the peg's shortfall; the peg starts where it did
        assert float(b["start_dz_peg"]) == pytest.approx(peg, abs=1e-6)
        assert float(b["start_dz_socket"]) == pytest.approx(peg, abs=2e-3)
        gap = [float(b[f"start_gap_{k}"]) for k in "xyz"]
        assert 0.15 < gap[2] < 0.20  # the trained vertical gap (peg tip 17.5 cm above), not ~0
        assert a["time_to_insert"] == "" or int(a["time_to_insert"]) <= 40
    assert "Start rule `relative`" in (tmp_path / "relative" / "table.md").read_text()
    assert np.isfinite([float(e["final_distance"]) for e in p + r]).all()


@pytest.mark.parametrize(
    ("arg", "needle"),
    [
        ("controller=pid", "controller='pid' is no reference controller"),
        ("start_rule=up", "start_rule='up' is unknown (choose from: paper, relative)"),
        ("learned=maybe", "learned='maybe' must be true or false"),
    ],
)
def test_eval_offsets_bad_reference_input_is_one_line_exit_2(tmp_path, arg, needle):
    proc = cli(tmp_path, "eval-offsets", "learned=false", "controller=scripted", "out=o", arg)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()

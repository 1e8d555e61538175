"""`cnfctl eval-offsets`, `play` and `ui` on tiny runs trained by the real entry point."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import QUICK_END, cli_env, run_command

pytestmark = [
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),  # SQLAlchemy in mlflow
    # one worker runs the module (`make test`: --dist loadgroup): the other does not wait for
    # the store below while this one trains it
    pytest.mark.xdist_group("eval_store"),
]

H = "env.horizon=20"
EVAL = [H, "offsets=[0.05,0.3]", "trials=3"]


def cli(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    return run_command([sys.executable, "-m", "cnfctl.cli", *args], tmp, cli_env(tmp), 240)


def read_csv(path: Path) -> list[list[str]]:
    with path.open(newline="") as f:
        return list(csv.reader(f))


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> dict:
    """Two finished tiny runs (cnf_ti and nn) and one eval-offsets run through the CLI.

    Made once per test session: pytest-xdist workers share it through a file lock.
    """
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    root = root if worker_id == "master" else root.parent
    tmp, ready = root / "evalstore", root / "evalstore" / "ready.json"
    with FileLock(str(root / "evalstore.lock")):
        if not ready.is_file():
            tmp.mkdir(exist_ok=True)
            proc = cli(
                tmp, "train", "policy=cnf_ti,nn", "algo=ppo", "train.epochs=1",
                "train.episodes_per_epoch=2", H, "train.n_envs=1", "train.eval_episodes=2",
                "train.progress=false", *QUICK_END,
            )  # fmt: skip
            assert proc.returncode == 0, proc.stderr
            finals = [json.loads(p.read_text()) for p in (tmp / "runs/train").rglob("final.json")]
            ids = {f["policy"]: f["run_id"] for f in finals}
            assert set(ids) == {"cnf_ti", "nn"}
            ev = cli(tmp, "eval-offsets", *EVAL, f"out={tmp}/eval1")
            assert ev.returncode == 0, ev.stderr
            ready.write_text(json.dumps({"ids": ids, "stdout": ev.stdout}))
    data = json.loads(ready.read_text())
    return {"tmp": tmp, "ids": data["ids"], "stdout": data["stdout"], "out": tmp / "eval1"}


def replay(run_dir: Path, offset: float, trials: int, **env: Any) -> list[float]:
    """The cell's episodes by hand: final distances of reset(seed=j, offset), mean actions."""
    from stable_baselines3 import PPO

    from cnfctl.envs.dual_arm import DualArmPegInHoleEnv

    model = PPO.load(run_dir / "model.zip", device="cpu")
    e = DualArmPegInHoleEnv(horizon=20, **env)
    dists = []
    try:
        for j in range(trials):
            obs, _ = e.reset(seed=j, options={"offset": offset})
            done = False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, term, trunc, info = e.step(action)
                done = term or trunc
            dists.append(info["distance"])
    finally:
        e.close()
    return dists


def run_dir(tmp: Path, run_id: str) -> Path:
    return next((tmp / "runs/train").rglob(run_id))


def test_table_shape_and_counts_match_replay(store: dict) -> None:
    tmp, ids, out = store["tmp"], store["ids"], store["out"]
    rows = read_csv(out / "table.csv")
    assert rows[0] == ["policy", "run", "direction", "0.05", "0.30"]
    assert [(r[0], r[1], r[2]) for r in rows[1:]] == [
        ("cnf_ti", ids["cnf_ti"], "+z"),
        ("cnf_ti", ids["cnf_ti"], "-z"),
        ("nn", ids["nn"], "+z"),
        ("nn", ids["nn"], "-z"),
    ]
    # +0.30 m is beyond the peg arm's exact reach: a best-effort start, the reached height shown
    for row in (rows[1], rows[3]):
        assert row[4].startswith("0/3 (peg +0.") and "socket" not in row[4]
        assert 0.08 < float(row[4].split("peg ")[1].rstrip(")")) < 0.15
    printed = store["stdout"]
    assert "(peg +0." in printed and ids["nn"] in printed
    md = (out / "table.md").read_text()
    assert md.count("| cnf_ti |") == 2 and "| 0.05 m | 0.30 m |" in md
    episodes = read_csv(out / "episodes.csv")[1:]
    for policy, rid in ids.items():
        for col, signed in ((3, 0.05), (3, -0.05), (4, -0.3), (4, 0.3)):
            dists = replay(run_dir(tmp, rid), signed, 3, start="best_effort")
            mine = [
                float(e[7])
                for e in episodes
                if e[0] == policy and float(e[3]) * int(e[2]) == pytest.approx(signed)
            ]
            assert mine == pytest.approx(dists, rel=1e-9, abs=1e-12)
            reached = [
                (float(e[9]), float(e[10]))
                for e in episodes
                if e[0] == policy and float(e[3]) * int(e[2]) == pytest.approx(signed)
            ]
            assert all(s == pytest.approx(signed, abs=1e-3) for s, _ in reached)  # socket: exact
            if signed < 0.1:
                assert all(p == pytest.approx(signed, abs=1e-3) for _, p in reached)
            # these 1-epoch policies never insert (success needs < 1 cm): 0/3 cells
            assert min(dists) > 0.01
            row = next(r for r in rows if r[0] == policy and r[2] == ("+z" if signed > 0 else "-z"))
            assert row[col].split(" ")[0] == "0/3"


def test_counts_with_successes_and_rerun_identical(store: dict) -> None:
    """With a looser success threshold some episodes count; counts = replayed distances below it,
    and an in-process rerun reproduces the CLI's files exactly."""
    from cnfctl.config import compose
    from cnfctl.experiments.evaluation.evaluate import eval_offsets

    tmp, ids = store["tmp"], store["ids"]
    uri = f"tracking.uri=sqlite:///{tmp}/mlflow.db"
    base = [*EVAL, f"runs_dir={tmp}/runs/train", uri]
    again = eval_offsets(compose("eval_offsets", [*base, f"out={tmp}/eval2"]))
    for name in ("table.csv", "episodes.csv", "table.md"):
        assert (again.out / name).read_text() == (store["out"] / name).read_text()
    # the same out again: the earlier table is replaced as a whole (no leftovers beside it)
    (again.out / "table.md").write_text("stale")
    eval_offsets(compose("eval_offsets", [*base, f"out={tmp}/eval2"]))
    assert (again.out / "table.md").read_text() == (store["out"] / "table.md").read_text()
    assert sorted(p.name for p in tmp.iterdir() if p.name.startswith(".tmp-")) == []

    dists = replay(run_dir(tmp, ids["cnf_ti"]), -0.05, 3)
    threshold = float(np.median(dists)) + 1e-9  # the median episode and the ones below count
    res = eval_offsets(
        compose(
            "eval_offsets",
            [
                *base,
                f"out={tmp}/eval3",
                f"env.success_threshold={threshold}",
                "directions=[-1]",
                "offsets=[0.05]",
                f"runs=['{ids['cnf_ti']}']",
            ],
        )
    )
    (cell,) = res.cells
    assert cell.successes == sum(d < threshold for d in dists) == 2
    assert read_csv(res.out / "table.csv")[1] == ["cnf_ti", ids["cnf_ti"], "-z", "2/3"]


def test_reuse_evaluates_only_new_runs_and_equals_a_full_evaluation(store: dict) -> None:
    """reuse=true: a table of one run, extended by a second, equals the evaluation of both from
    scratch (read-back episodes are the rolled-out ones to the bit); other settings reuse
    nothing."""
    from cnfctl.config import compose
    from cnfctl.experiments.evaluation.evaluate import eval_offsets

    tmp, ids = store["tmp"], store["ids"]
    base = [*EVAL, f"runs_dir={tmp}/runs/train", f"tracking.uri=sqlite:///{tmp}/mlflow.db"]
    out = tmp / "reuse"
    first = eval_offsets(compose("eval_offsets", [*base, f"out={out}", f"runs=['{ids['nn']}']"]))
    assert {c.label for c in first.cells} == {"nn"}
    # mark one episode of the first table: if it is rolled out again, the mark is gone
    orig = read_csv(out / "episodes.csv")
    rows = [list(r) for r in orig]
    rows[1][rows[0].index("final_distance")] = "0.123456789"
    with (out / "episodes.csv").open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    both = eval_offsets(compose("eval_offsets", [*base, f"out={out}", "reuse=true"]))
    assert {c.label for c in both.cells} == {"cnf_ti", "nn"}
    again = read_csv(out / "episodes.csv")
    assert rows[1] in again  # the nn cells were read back, not rolled out
    # everything else is the evaluation of both runs from scratch (the fixture's), to the bit
    full = [rows[1] if r == orig[1] else r for r in read_csv(store["out"] / "episodes.csv")]
    assert sorted(map(tuple, again)) == sorted(map(tuple, full))
    # the same settings spelled out read back again; other settings read back nothing
    eval_offsets(compose("eval_offsets", [*base, f"out={out}", "reuse=true", "seed=0"]))
    assert rows[1] in read_csv(out / "episodes.csv")
    eval_offsets(compose("eval_offsets", [*base, f"out={out}", "reuse=true", "trials=2"]))
    assert rows[1] not in read_csv(out / "episodes.csv")


@pytest.mark.parametrize(
    "launcher",
    [
        ["launcher=local", "launcher.jobs=2"],
        ["launcher=slurm", "launcher.cluster=local", "launcher.jobs=2"],
    ],
    ids=["local", "submitit-local"],
)
def test_parallel_launchers_same_table(store: dict, launcher: list[str]) -> None:
    """The cells fanned out over worker processes / submitit give the serial CLI's files.
    Through submitit (a fresh process per cell) the table has one offset: its 4 cells (2 runs x
    2 directions, more than ``launcher.jobs``) against the serial evaluation of the same."""
    from cnfctl.config import compose
    from cnfctl.experiments.evaluation.evaluate import eval_offsets

    tmp = store["tmp"]
    name = launcher[0].split("=")[1]
    submitit = tmp / f"submitit-{os.getpid()}"
    settings = [
        *EVAL,
        *(["offsets=[0.05]"] if name == "slurm" else []),
        f"runs_dir={tmp}/runs/train",
        f"tracking.uri=sqlite:///{tmp}/mlflow.db",
    ]
    folder = [f"launcher.folder={submitit}"] if name == "slurm" else []
    out = tmp / f"eval-{name}-{os.getpid()}"
    cfg = compose("eval_offsets", [*settings, *launcher, *folder, f"out={out}"])
    assert cfg.launcher.name == name
    res = eval_offsets(cfg)
    serial = store["out"]
    if name == "slurm":
        serial = tmp / f"eval-serial-{os.getpid()}"
        eval_offsets(compose("eval_offsets", [*settings, f"out={serial}"]))
    for f in ("table.csv", "episodes.csv", "table.md"):
        assert (res.out / f).read_bytes() == (serial / f).read_bytes(), f
    cells = 2 * (2 if name == "slurm" else 4)  # 2 runs x (offsets x 2 directions)
    assert len(read_csv(res.out / "episodes.csv")) == 1 + cells * 3
    if name == "slurm":  # really went through submitit: one job folder per cell
        assert len(list(submitit.iterdir())) >= 1


def test_launcher_bad_input_one_line(store: dict) -> None:
    proc = cli(store["tmp"], "eval-offsets", "launcher=local", "launcher.jobs=0")
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: launcher.jobs=0 must be a positive integer")
    assert proc.stderr.count("\n") == 1, proc.stderr


def test_mlflow_run_links_and_metrics(store: dict) -> None:
    from mlflow.tracking import MlflowClient

    tmp, ids = store["tmp"], store["ids"]
    rid = store["stdout"].split("mlflow run:")[1].split()[0]
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp}/mlflow.db")
    run = client.get_run(rid)
    assert client.get_experiment(run.info.experiment_id).name == "eval-offsets"
    assert set(run.data.tags["cnfctl.evaluated_runs"].split(",")) == set(ids.values())
    assert run.data.tags["cnfctl.evaluated.nn"] == ids["nn"]
    m = run.data.metrics
    assert m["success_p0.05_cnf_ti"] == 0.0 and m["success_m0.30_nn"] == 0.0
    assert m["success_p0.30_nn"] == 0.0  # a best-effort cell, with the height the peg reached
    assert 0.08 < m["start_dz_peg_p0.30_nn"] < 0.15 and "start_dz_socket_p0.30_nn" not in m
    assert {"table.csv", "table.md"} <= {a.path for a in client.list_artifacts(rid)}


@pytest.mark.parametrize(
    ("args", "start"),
    [
        (["trials=0"], "error: trials=0 "),
        (["runs=deadbeef"], "error: no finished run 'deadbeef' in runs/train — "),
        (["out=runs"], "error: output folder runs exists and is not empty; choose another out="),
    ],
)
def test_bad_input_one_line(store: dict, args: list[str], start: str) -> None:
    proc = cli(store["tmp"], "eval-offsets", *args)
    assert proc.returncode == 2
    assert proc.stderr.startswith(start) and proc.stderr.count("\n") == 1, proc.stderr
    assert "Traceback" not in proc.stderr


def test_empty_store_one_line(tmp_path: Path) -> None:
    proc = cli(tmp_path, "eval-offsets")
    assert proc.returncode == 2
    assert proc.stderr == (
        "error: no finished training runs in runs/train — run `cnfctl train` first\n"
    )


def test_best_run_per_policy(tmp_path: Path) -> None:
    from cnfctl.experiments.evaluation.evaluate import best_per_policy
    from cnfctl.runs import RunRecord

    def rec(rid: str, policy: str, succ: float, ret: float) -> RunRecord:
        final = {"run_id": rid, "eval_success_rate": succ, "eval_return": ret}
        return RunRecord(tmp_path / rid, policy, 0, {}, final)

    best = best_per_policy(
        [
            rec("a", "nn", 0.5, -9.0),
            rec("b", "nn", 0.8, -20.0),
            rec("c", "nn", 0.8, -10.0),
            rec("d", "cnf_ti", 0.0, -5.0),
            rec("e", "cnf_ti", 0.0, -5.0),
        ]
    )
    assert {k: v.final["run_id"] for k, v in best.items()} == {"cnf_ti": "d", "nn": "c"}


def test_pool_with_runs_pools_just_those_runs(store: dict, tmp_path: Path) -> None:
    """pool=true pools every finished run of each policy; with runs=..., only the named ones
    (one row per policy either way)."""
    import shutil

    from cnfctl.config import compose
    from cnfctl.experiments.evaluation.evaluate import _evaluated
    from cnfctl.runs import record_id

    src = run_dir(store["tmp"], store["ids"]["nn"])
    for rid in ("aaa", "bbb", "ccc"):
        shutil.copytree(src, tmp_path / rid)
        final = json.loads((tmp_path / rid / "final.json").read_text())
        (tmp_path / rid / "final.json").write_text(json.dumps({**final, "run_id": rid}))

    def pooled(*args: str) -> dict[str, list[str]]:
        cfg = compose("eval_offsets", [f"runs_dir={tmp_path}", "pool=true", *args])
        return {label: [record_id(r) for r in recs] for label, recs in _evaluated(cfg).items()}

    assert pooled() == {"nn": ["aaa", "bbb", "ccc"]}
    assert pooled("runs=[ccc,aaa]") == {"nn": ["aaa", "ccc"]}


def test_play_writes_gif(store: dict) -> None:
    import imageio.v3 as iio

    tmp, rid = store["tmp"], store["ids"]["cnf_ti"]
    proc = cli(tmp, "play", rid, H, "--episodes", "2", "--offset", "-0.05", "--out", "play")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("episode 0: return ") and lines[1].startswith("episode 1")
    dists = replay(run_dir(tmp, rid), -0.05, 2)
    assert f"final distance {dists[1] * 100:.2f} cm, success False" in lines[1]
    assert lines[2].startswith("inserted 0/2")
    episodes = read_csv(tmp / "play/episodes.csv")
    assert [float(e[7]) for e in episodes[1:]] == pytest.approx(dists, rel=1e-9)
    assert (tmp / "play/config.yaml").is_file()
    frames = iio.imread(tmp / "play/play.gif")
    assert frames.shape[0] == 1 + 20 // 5 and frames.shape[1:3] == (480, 640)  # conf/play.yaml
    assert frames.std() > 0  # a rendered scene, not a blank image


def test_ui_dry_run(tmp_path: Path) -> None:
    proc = cli(tmp_path, "ui", "port=5055", "--dry-run")
    assert proc.returncode == 0, proc.stderr
    what, cmd = proc.stdout.splitlines()
    assert what == f"would serve sqlite:///{tmp_path}/mlflow.db on 127.0.0.1:5055"
    assert f"mlflow ui --backend-store-uri sqlite:///{tmp_path}/mlflow.db --host 127.0.0.1 " in cmd
    assert "--port 5055 --workers 1" in cmd


def test_exact_starts_make_unreachable_cells_na(store: dict) -> None:
    from cnfctl.config import compose
    from cnfctl.experiments.evaluation.evaluate import eval_offsets

    tmp = store["tmp"]
    uri = f"tracking.uri=sqlite:///{tmp}/mlflow.db"
    res = eval_offsets(
        compose(
            "eval_offsets",
            [*EVAL, f"runs_dir={tmp}/runs/train", uri, f"out={tmp}/exact", "env.start=exact"],
        )
    )
    rows = read_csv(res.out / "table.csv")
    assert rows[1][4] == rows[3][4] == "n/a" and rows[2][4] != "n/a"  # +0.30 n/a, -0.30 not
    assert "n/a: the arms cannot reach that start exactly" in (res.out / "table.md").read_text()


def test_play_unreachable_offset_one_line(store: dict) -> None:
    """An offset the arms cannot reach exactly: one line naming it and the reachable range."""
    tmp, ids = store["tmp"], store["ids"]
    out = tmp / "play-unreachable"
    proc = cli(tmp, "play", ids["cnf_ti"], "--offset", "0.2", "--out", str(out), "env.start=exact")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "offset=0.2" in proc.stderr and "[-0.30, +0.05]" in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    "ref,needle",
    [
        ("run=abc", "give the run as the first argument, without run= (cnfctl play abc)"),
        ("no-such-id", "no finished run 'no-such-id' in"),
    ],
)
def test_play_names_a_bad_run_in_one_line(store: dict, ref: str, needle: str) -> None:
    tmp = store["tmp"]
    proc = cli(tmp, "play", ref, "runs_dir=runs/train")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and needle in proc.stderr, proc.stderr


def test_play_without_a_runs_folder_names_the_run(tmp_path: Path) -> None:
    proc = cli(tmp_path, "play", "abc123")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "no run 'abc123': not a folder, and there is no runs/train" in proc.stderr


def test_a_run_is_found_by_its_folder_its_folder_name_or_its_run_id(tmp_path: Path) -> None:
    """RunFolder.resolve, the lookup of play and verify: a folder as given; an id below
    ``runs_dir`` as ``<experiment>/<id>`` (finished or not), else as the ``run_id`` in a
    finished run's ``final.json`` (an exported ``<entry>/seed<k>``); a damaged run elsewhere
    does not hide it, and an id is a name, never a pattern."""
    from cnfctl.runs import RunFolder

    train = tmp_path / "runs" / "train"
    (train / "exp" / "abc").mkdir(parents=True)
    exported = tmp_path / "results" / "runs" / "cnf_ti" / "seed3"
    exported.mkdir(parents=True)
    (exported / "final.json").write_text(
        json.dumps({"run_id": "f00d", "policy": "cnf_ti", "seed": 3})
    )
    (tmp_path / "results" / "runs" / "broken").mkdir()
    (tmp_path / "results" / "runs" / "broken" / "final.json").write_text("{not json")
    results = tmp_path / "results" / "runs"
    assert RunFolder.resolve(str(exported), train).path == exported
    assert RunFolder.resolve("abc", train).path == train / "exp" / "abc"
    assert RunFolder.resolve("f00d", results).path == exported
    assert RunFolder.resolve("seed3", results).path == exported
    for ref, runs_dir in [("nosuch", train), ("*", train), ("abc", tmp_path / "none")]:
        assert RunFolder.resolve(ref, runs_dir) is None, ref

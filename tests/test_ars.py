"""Parameter-space search (`algo=ars`) through the real entry point, with tiny budgets: runs,
exact budgets, antithetic starts, determinism, resume, selection, and bad input."""

from __future__ import annotations

import json
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import QUICK_END, run_cli

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

# 2 x 4 directions = 8 episodes per update = one epoch of 8 x 20 env steps
TINY = [
    "algo=ars",
    "algo.n_delta=4",
    "algo.n_top=2",
    "train.episodes_per_epoch=8",
    "env.horizon=20",
    "train.eval_episodes=4",
    "train.eval_every=1",
    "train.progress=false",
    *QUICK_END,
]
TIMING = {"env_steps_per_s", "wall_clock_s", "rollout_s", "update_s"}


def cnfctl(tmp: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return run_cli(tmp, "train", *args, timeout=timeout)


def run_folders(tmp: Path, experiment: str = "train") -> list[Path]:
    return sorted(p.parent for p in (tmp / "runs" / "train" / experiment).glob("*/config.yaml"))


def rows(folder: Path) -> list[dict]:
    from cnfctl.runs import read_metrics_csv

    return [
        {k: v for k, v in r.items() if k not in TIMING}
        for r in read_metrics_csv(folder / "metrics.csv")
    ]


@pytest.mark.parametrize("policy", ["cnf_ti", "cnf_n", "nn"])
def test_ars_trains_every_policy_with_an_exact_budget_and_a_loadable_model(tmp, policy):
    proc = cnfctl(tmp, f"policy={policy}", "train.epochs=2", *TINY)
    assert proc.returncode == 0, proc.stderr
    (folder,) = run_folders(tmp)
    final = json.loads((folder / "final.json").read_text())
    assert final["algo"] == "ars" and final["policy"] == policy
    assert final["env_steps"] == 2 * 8 * 20  # every candidate episode counted, exactly
    epochs = rows(folder)
    assert [r["env_steps"] for r in epochs] == [160, 320]
    assert all(r["episodes"] == 8 for r in epochs)
    # 4 evaluation episodes every epoch: rates k/4; rewards are costs; the last is the final
    assert all(4 * r["eval_success_rate"] in (0, 1, 2, 3, 4) for r in epochs)
    assert all(r["eval_return"] < 0 for r in epochs)
    assert final["eval_success_rate"] == epochs[-1]["eval_success_rate"]
    assert final["eval_return"] == epochs[-1]["eval_return"]
    # the saved model is the search point: its torch mean equals the batched population mean
    from cnfctl.learners.registry import load_policy

    model = load_policy(folder / "model.zip", "ars")
    obs = np.random.default_rng(0).normal(size=(5, 12)) * 0.2
    with torch.no_grad():
        ref = model.policy(torch.as_tensor(obs, dtype=torch.float32)).double().numpy()
    w = model.weights.double().numpy()[None]
    np.testing.assert_allclose(model.act(w, 5)(obs), ref, rtol=1e-5, atol=1e-5)
    assert model.weights.numel() == model.population.n_params > 0


def test_the_cnf_policies_start_at_linear_consensus(tmp):
    """Epoch 0 of ARS is the identity flow: the search starts from linear consensus."""
    from cnfctl.config import compose
    from cnfctl.learners import loop
    from cnfctl.learners.search import ars
    from cnfctl.schema import parse

    cfg = parse(compose("train", TINY))
    model = ars.LEARNER.build(cfg, loop.make_vec_env(cfg))
    obs = np.random.default_rng(1).normal(size=(3, 12)) * 0.2
    u = model.act(model.weights.double().numpy()[None], 3)(obs)
    e = obs[:, 0:3] - obs[:, 6:9]
    np.testing.assert_allclose(u[:, :3], -100 * e - 10 * obs[:, 3:6], atol=1e-5)
    assert float(model.weights.abs().sum()) > 0  # not zeroed: the hidden layers keep their init


def test_plus_and_minus_candidates_start_from_the_same_states():
    from cnfctl.learners.search.loop import start_seeds

    seeds = start_seeds(run_seed=3, n_delta=4, E=2, update=5, starts="paired")
    assert len(seeds) == 16
    assert seeds[:8] == seeds[8:]  # candidate p and p + n_delta: same starts
    assert len(set(seeds[:8])) == 8  # different directions, different starts
    assert start_seeds(run_seed=3, n_delta=4, E=2, update=6, starts="paired") != seeds


def test_same_seed_same_curve_and_other_seed_another(tmp):
    assert cnfctl(tmp, "train.epochs=2", "experiment=a", "seed=0,1", *TINY).returncode == 0
    assert cnfctl(tmp, "train.epochs=2", "experiment=b", *TINY).returncode == 0
    by_seed = {json.loads((f / "final.json").read_text())["seed"]: f for f in run_folders(tmp, "a")}
    (b,) = run_folders(tmp, "b")
    assert rows(by_seed[0]) == rows(b)  # seed 0 again, in another process
    assert rows(by_seed[0]) != rows(by_seed[1])


def test_a_stopped_run_resumes_exactly(tmp, monkeypatch):
    ref = cnfctl(tmp, "train.epochs=4", "train.checkpoint_every=1", "experiment=ref", *TINY)
    assert ref.returncode == 0, ref.stderr
    (ref_folder,) = run_folders(tmp, "ref")
    from mlflow.tracking import MlflowClient
    from omegaconf import OmegaConf

    from cnfctl import tracking
    from cnfctl.experiments.launch.job import train_one
    from cnfctl.experiments.launch.sweep import create_runs, prepare

    monkeypatch.chdir(tmp)
    points = prepare(["train.epochs=4", "train.checkpoint_every=1", *TINY])
    cfg = points[0][1]
    cfg["tracking"]["uri"] = f"sqlite:///{tmp}/mlflow.db"
    tracking.configure(cfg["tracking"]["uri"])
    _, (job,) = create_runs(points, [], "test")
    stopped = train_one(job.cfg, job.run_id, on_epoch=lambda row: row["epoch"] == 2)
    assert stopped.status == "KILLED" and stopped.epochs == 2
    done = train_one(job.cfg, job.run_id)
    assert done.status == "FINISHED" and done.env_steps == 4 * 160
    folder = Path(MlflowClient().get_run(job.run_id).data.tags["cnfctl.run_dir"])
    assert rows(folder) == rows(ref_folder)
    assert OmegaConf.load(folder / "config.yaml").algo.name == "ars"


def test_select_best_reports_the_best_validated_snapshot(tmp):
    """select=best: 2 training epochs (snapshots at 1 and 2), then 2 validation epochs that make
    no update and validate one snapshot each on the same validation starts (in the budget); the
    model reported is the best validated snapshot."""
    args = [*TINY, "algo.select=best", "algo.select_epochs=2", "algo.snapshot_every=1"]
    proc = cnfctl(tmp, "train.epochs=4", "train.checkpoint_every=1", *args)
    assert proc.returncode == 0, proc.stderr
    (folder,) = run_folders(tmp)
    epochs = rows(folder)
    assert [r["env_steps"] for r in epochs] == [160, 320, 480, 640]
    assert [r.get("validated_epoch") for r in epochs[2:]] == [1, 2]
    scores = [(r["validation_success_rate"], r["validation_return"]) for r in epochs[2:]]
    best = 1 + max(range(2), key=lambda i: scores[i])
    assert epochs[-1]["best_epoch"] == best
    from cnfctl.learners.registry import load_policy

    final = load_policy(folder / "model.zip", "ars").weights
    snap = load_policy(folder / f"checkpoints/epoch_{best:04d}/model.zip", "ars").weights
    assert torch.equal(final, snap)
    last = load_policy(folder / "checkpoints/epoch_0002/model.zip", "ars").weights
    at_end = load_policy(folder / "checkpoints/epoch_0004/model.zip", "ars")
    assert torch.equal(at_end.weights, last) or best == 2  # no update while validating


def test_linear_consensus_has_nothing_to_search_and_still_runs(tmp):
    proc = cnfctl(tmp, "flow.layers=0", "train.epochs=2", *TINY)
    assert proc.returncode == 0, proc.stderr
    (folder,) = run_folders(tmp)
    epochs = rows(folder)
    assert epochs[0]["eval_return"] == epochs[1]["eval_return"]  # the same controller


def _no_runs(tmp: Path) -> bool:
    with sqlite3.connect(tmp / "mlflow.db") as con:
        return con.execute("select count(*) from runs").fetchone()[0] == 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["algo=ppo", "algo.n_delta=4"], "'algo.n_delta': it is a key of algo=ars"),
        (["algo=ars", "algo.clip_range=0.2"], "'algo.clip_range': it is a key of algo=ppo"),
        (["algo=ars", "exploration=gains"], "use exploration=white"),
        (["algo=ars", "algo.n_delta=10"], "20 episodes per update"),
        (["algo=ars", "algo.delta_std=0"], "algo.delta_std=0.0 must be > 0"),
        (["algo=ars", "algo.delta_std=-0.1"], "algo.delta_std=-0.1 must be > 0"),
        (["algo=ars", "algo.n_top=17"], "algo.n_top=17 must not exceed algo.n_delta=16"),
        (["algo=ars", "algo.lr_final=0"], "algo.lr_final=0.0 must be a fraction in (0, 1]"),
        (["algo=ars", "algo.starts=same"], "algo.starts='same' is unknown"),
        (["algo=ars", "algo.select=top"], "algo.select='top' is unknown"),
        (["algo=ars", "algo.fitness=ranks"], "algo.fitness='ranks' is unknown"),
        (
            ["algo=ars", "algo.validation_starts=wid"],
            "algo.validation_starts='wid' is unknown — did you mean 'wide'? (choose from: ",
        ),
        (["algo=ars", "algo.select=best", "algo.select_epochs=30"], "do not fit in the 95"),
        (["algo=ars", "algo.normalize_observations=true"], "needs policy=nn"),
        (["algo=ars", "algo.warm_start_epochs=2"], "needs a CNF policy with flow.axis_scale=true"),
        (["algo=ars", "algo.search=couplings"], "it needs flow.axis_scale=true"),
        (
            [
                "algo=ars",
                "flow.axis_scale=true",
                "algo.search=couplings",
                "algo.warm_start_epochs=2",
            ],
            "which algo.search=couplings keeps fixed",
        ),
        (["algo=ars", "policy=nn", "algo.search=couplings"], "needs a CNF policy"),
    ],
)
def test_bad_ars_input_is_one_line_and_leaves_no_run(tmp, args, needle):
    proc = cnfctl(tmp, *args, "train.progress=false")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and _no_runs(tmp)


CMA = [
    "algo=cma",
    "algo.n_delta=2",
    "train.episodes_per_epoch=8",
    "env.horizon=20",
    "train.eval_episodes=4",
    "train.eval_every=1",
    "train.progress=false",
    *QUICK_END,
]


def test_cma_es_runs_resumes_exactly_and_reports_its_step_size(tmp, monkeypatch):
    """algo=cma: 2 x 2 candidates x 2 shared episodes per generation; a run stopped after
    epoch 2 and resumed equals the uninterrupted run (the CMA-ES state is checkpointed)."""
    ref = cnfctl(tmp, "train.epochs=4", "train.checkpoint_every=1", "experiment=ref", *CMA)
    assert ref.returncode == 0, ref.stderr
    (ref_folder,) = run_folders(tmp, "ref")
    epochs = rows(ref_folder)
    assert [r["env_steps"] for r in epochs] == [160, 320, 480, 640]
    assert all(r["delta_std"] > 0 for r in epochs) and epochs[0]["delta_std"] != 0.03
    from mlflow.tracking import MlflowClient

    from cnfctl import tracking
    from cnfctl.experiments.launch.job import train_one
    from cnfctl.experiments.launch.sweep import create_runs, prepare

    monkeypatch.chdir(tmp)
    points = prepare(["train.epochs=4", "train.checkpoint_every=1", *CMA])
    cfg = points[0][1]
    cfg["tracking"]["uri"] = f"sqlite:///{tmp}/mlflow.db"
    tracking.configure(cfg["tracking"]["uri"])
    _, (job,) = create_runs(points, [], "test")
    assert train_one(job.cfg, job.run_id, on_epoch=lambda r: r["epoch"] == 2).status == "KILLED"
    assert train_one(job.cfg, job.run_id).status == "FINISHED"
    folder = Path(MlflowClient().get_run(job.run_id).data.tags["cnfctl.run_dir"])
    assert rows(folder) == rows(ref_folder)


def test_warm_start_searches_the_axis_scale_first(tmp):
    """algo.warm_start_epochs=1: epoch 1 moves only the per-axis scale; epoch 2 the rest too."""
    args = [*TINY, "flow.axis_scale=true", "algo.warm_start_epochs=1", "train.checkpoint_every=1"]
    proc = cnfctl(tmp, "train.epochs=2", "train.gif=false", *args)
    assert proc.returncode == 0, proc.stderr
    (folder,) = run_folders(tmp)
    from cnfctl.config import compose
    from cnfctl.learners.loop import make_vec_env
    from cnfctl.learners.registry import load_policy
    from cnfctl.learners.search import ars
    from cnfctl.schema import parse

    cfg = parse(compose("train", [*args, "train.epochs=2"]))
    start = ars.LEARNER.build(cfg, make_vec_env(cfg))
    names = start.policy.searched()
    sizes = [p.numel() for p in start.policy.parameters()]
    pairs = zip(names, sizes, strict=True)
    axis = torch.cat([torch.full((n,), name.endswith("raw")) for name, n in pairs])
    w0 = start.weights
    w1 = load_policy(folder / "checkpoints/epoch_0001/model.zip", "ars").weights
    w2 = load_policy(folder / "checkpoints/epoch_0002/model.zip", "ars").weights
    assert torch.equal(w1[~axis], w0[~axis]) and not torch.equal(w1[axis], w0[axis])
    assert not torch.equal(w2[~axis], w1[~axis])


def test_searching_the_couplings_keeps_the_axis_gains(tmp):
    """algo.search=couplings: a trained run moves the couplings; its per-axis scale is still the
    start's, so the gains K = k e^{2a} are flow.axis_gains."""
    gains = "flow.axis_gains=[1000,1000,100]"
    args = [*TINY, "flow.axis_scale=true", gains, "algo.search=couplings"]
    proc = cnfctl(tmp, "train.epochs=1", "train.gif=false", *args)
    assert proc.returncode == 0, proc.stderr
    (folder,) = run_folders(tmp)
    from cnfctl.learners.registry import load_policy

    mean = load_policy(folder / "model.zip", "ars").policy.mean
    K = 100.0 * torch.exp(2 * mean.flow.log_scale.detach())
    torch.testing.assert_close(K, torch.tensor([1000.0, 1000.0, 100.0]), rtol=1e-5, atol=1e-3)
    heads = [p for n, p in mean.named_parameters() if n.endswith("_W3")]
    assert any(bool(p.abs().max() > 0) for p in heads)  # identity start: W3 = 0 until searched

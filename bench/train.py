"""Throughput of the full PPO loop of `cnfctl train` (collection + update), side by side.

    .venv/bin/python bench/train.py [--epochs 2] [--skip-parallel]

1. CNF-TI, CNF-N and NN with the default settings (conf/train.yaml: 4 envs, 20 episodes x 250
   steps per epoch, PPO 10 x minibatch 128), epochs interleaved round-robin so that machine noise
   hits all three alike; env steps/s per policy (median over epochs), split into collection and
   update time, plus the bare env (zero actions, same envs) for reference.
2. ``launcher=local launcher.jobs=2``: two real jobs through the launcher (spawned workers, SQLite
   MLflow store) against one job alone; aggregate env steps/s from the runs' own per-epoch
   ``env_steps_per_s``.

Targets (README, "Benchmarks"): CNF-TI >= 0.7x NN; NN >= 1000 env steps/s on one core;
jobs=2 >= 1.7x one job.
Each line prints PASS or MISS. Ratios are measured in this one run, on this machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from cnfctl.config import compose
from cnfctl.learners.loop import make_vec_env, steps_per_epoch, validate
from cnfctl.learners.ppo import build_model, run_epoch

POLICIES = ("cnf_ti", "cnf_n", "nn")


def config(policy: str, *overrides: str) -> dict:
    cfg = OmegaConf.to_container(compose("train", [f"policy={policy}", *overrides]), resolve=True)
    validate(cfg)
    return cfg


def bare_env_rate(vec_env, steps: int) -> float:
    """Env steps/s of the same vectorized envs with zero actions (no policy, no learning)."""
    vec_env.reset()
    zeros = np.zeros((vec_env.num_envs, 6), dtype=np.float32)
    t0 = time.perf_counter()
    for _ in range(steps // vec_env.num_envs):
        vec_env.step(zeros)
    return steps / (time.perf_counter() - t0)


def time_env_steps(vec_env) -> list[float]:
    """Accumulate the time spent inside ``env.step`` (the physics) into the returned cell."""
    spent = [0.0]
    for env in vec_env.envs:
        step = env.step

        def timed(action, step=step):
            t0 = time.perf_counter()
            out = step(action)
            spent[0] += time.perf_counter() - t0
            return out

        env.step = timed
    return spent


def single_process(epochs: int) -> dict[str, dict[str, float]]:
    torch.set_num_threads(1)
    torch.distributions.Distribution.set_default_validate_args(False)
    setups = {}
    for name in POLICIES:
        cfg = config(name)
        vec_env = make_vec_env(cfg)
        setups[name] = (cfg, vec_env, build_model(cfg, vec_env), time_env_steps(vec_env))
    rows: dict[str, list[dict]] = {name: [] for name in POLICIES}
    for epoch in range(1, epochs + 1):
        for name, (cfg, vec_env, model, spent) in setups.items():
            spent[0] = 0.0
            c0 = time.thread_time()
            row = run_epoch(model, vec_env, 0, epoch, steps_per_epoch(cfg))
            row["cpu_s"] = time.thread_time() - c0
            row["env_s"] = spent[0]
            rows[name].append(row)
    out = {}
    for name, (cfg, vec_env, _, _) in setups.items():
        r = rows[name]
        per = steps_per_epoch(cfg)
        med = {k: statistics.median(x[k] for x in r) for k in ("rollout_s", "update_s", "env_s")}
        out[name] = {
            "steps_per_s": statistics.median(x["env_steps_per_s"] for x in r),
            "cpu_steps_per_s": per / statistics.median(x["cpu_s"] for x in r),
            **med,
            "collect_steps_per_s": per / med["rollout_s"],
            "policy_side_steps_per_s": per / (med["rollout_s"] + med["update_s"] - med["env_s"]),
            "bare_env_steps_per_s": bare_env_rate(vec_env, 2000),
        }
        vec_env.close()
    return out


def launcher_rate(jobs: int, epochs: int, tmp: Path) -> tuple[float, float]:
    """(aggregate env steps/s from per-epoch metrics, from wall clock incl. start-up) of a sweep."""
    from cnfctl.experiments.launch import run_sweep
    from cnfctl.runs import read_metrics_csv

    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{tmp}/mlflow.db"
    cwd = os.getcwd()
    os.chdir(tmp)
    try:
        launcher = ["launcher=local", f"launcher.jobs={jobs}"] if jobs > 1 else []
        t0 = time.perf_counter()
        sweep = run_sweep(
            [
                f"seed=0..{jobs - 1}",
                "policy=cnf_ti",
                f"train.epochs={epochs}",
                "train.progress=false",
                f"train.eval_every={epochs + 1}",
                "train.eval_episodes=4",
                f"experiment=bench-{jobs}",
                *launcher,
            ],
            command="bench/train.py",
        )
        wall = time.perf_counter() - t0
    finally:
        os.chdir(cwd)
    assert all(r.status == "FINISHED" for r in sweep.results), sweep.results
    per_job = []
    for r in sweep.results:
        rows = read_metrics_csv(Path(r.run_dir) / "metrics.csv")
        per_job.append(statistics.median(x["env_steps_per_s"] for x in rows))
    total_steps = sum(r.env_steps for r in sweep.results)
    return sum(per_job), total_steps / wall


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=2, help="epochs per policy (default 2)")
    parser.add_argument("--skip-parallel", action="store_true", help="only the single-process part")
    args = parser.parse_args()

    print(
        f"PPO loop, default settings, {args.epochs} interleaved epochs per policy "
        f"(5000 env steps each), torch threads 1"
    )
    print(load_note())
    res = single_process(args.epochs)
    print(
        f"{'policy':8s} {'steps/s':>8s} {'cpu st/s':>9s} {'collect/s':>10s} {'rollout s':>10s}"
        f" {'in env s':>9s} {'update s':>9s} {'w/o env/s':>10s} {'bare env/s':>11s}"
    )
    for name, r in res.items():
        print(
            f"{name:8s} {r['steps_per_s']:8.0f} {r['cpu_steps_per_s']:9.0f} "
            f"{r['collect_steps_per_s']:10.0f} "
            f"{r['rollout_s']:10.2f} {r['env_s']:9.2f} {r['update_s']:9.2f} "
            f"{r['policy_side_steps_per_s']:10.0f} {r['bare_env_steps_per_s']:11.0f}"
        )
    print(
        "  cpu st/s: per second of this thread's CPU time (robust to other load on the machine);\n"
        "  in env s: time inside env.step during the rollout (more for policies that move the "
        "arms);\n  w/o env/s: steps/s of all but env.step; bare env: the same envs, zero actions"
    )
    ti, cn, nn = (res[p]["steps_per_s"] for p in POLICIES)
    cti, ccn, cnn = (res[p]["cpu_steps_per_s"] for p in POLICIES)
    print(f"CNF-TI / NN = {ti / nn:.2f} (target >= 0.70)  {verdict(ti / nn >= 0.7)}")
    print(f"CNF-N  / NN = {cn / nn:.2f} (for reference)")
    print(
        f"on CPU time: CNF-TI / NN = {cti / cnn:.2f}, CNF-N / NN = {ccn / cnn:.2f}, "
        f"NN = {cnn:.0f} steps per CPU-second"
    )
    print(f"NN = {nn:.0f} env steps/s on one core (target >= 1000)  {verdict(nn >= 1000)}")
    if args.skip_parallel:
        return 0
    epochs = max(args.epochs, 3)
    print(load_note())
    with tempfile.TemporaryDirectory() as tmp:
        one, one_wall = launcher_rate(1, epochs, Path(tmp))
        two, two_wall = launcher_rate(2, epochs, Path(tmp))
    print(
        f"launcher=local jobs=2 (CNF-TI, {epochs} epochs per job): aggregate {two:.0f} steps/s "
        f"vs one job {one:.0f} steps/s = {two / one:.2f}x (target >= 1.70)  "
        f"{verdict(two / one >= 1.7)}"
    )
    print(
        f"  wall clock incl. start-up and evaluation: {two_wall:.0f} vs {one_wall:.0f} steps/s "
        f"= {two_wall / one_wall:.2f}x; cores: {os.cpu_count()}"
    )
    return 0


def load_note() -> str:
    load = os.getloadavg()[0]
    cores = os.cpu_count() or 1
    return f"load average {load:.1f} on {cores} cores" + (
        "  (machine busy: wall-clock figures are pessimistic)" if load > 0.5 * cores else ""
    )


if __name__ == "__main__":
    sys.exit(main())

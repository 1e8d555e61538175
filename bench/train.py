"""Throughput of the training loops of `cnfctl train`, side by side, and the study's wall clock.

    .venv/bin/python bench/train.py [--epochs 2] [--skip-parallel] [--skip-study] [--skip-workers]

1. PPO (``algo=ppo``, the paper's setting, not the policies' presets: one env per episode of
   the epoch, 20 episodes x 250 steps, 10 x minibatch 128) for NN, CNF-TI and CNF-N, epochs
   interleaved round-robin so that machine noise hits all alike; env steps/s per policy (median
   over epochs, collection + update), and the bare environment: the same envs stepped with zero
   actions.
2. ARS (conf/algo/ars.yaml: 32 candidate episodes per epoch, one batched policy call per step)
   for CNF-TI, against the bare rate of its own 32 envs.
3. The projected wall clock of the whole study: every entry of conf/study.yaml x its seeds at the
   training budget, from each entry's measured env steps/s (one timed epoch after a warm-up) and
   one measured deterministic evaluation, with ``launcher.jobs`` runs in parallel (one core
   each), plus Table I (best run and pooled) at the measured single-env evaluation rate.
4. ``launcher=local launcher.jobs=2``: two real jobs against one job alone (aggregate rate).
5. One ARS CNF-TI run with ``train.workers=2`` (its envs in two processes, cnfctl/envs/workers.py)
   against the same run with one, epochs alternating (which goes first swaps every round) so that
   machine noise hits both alike; the ratio of the medians and the spread of the per-round ratios.

Parts 1-4 run every job in one process (``train.workers=1``). Targets, PASS or MISS per line, all
ratios measured in this one run: PPO CNF-TI >= 0.8x PPO NN; PPO NN >= 0.5x its bare environment;
ARS CNF-TI >= 0.8x its bare environment; the study's projected wall clock <= 1.5x its floor (its
env steps at the bare environment's rate, part 3); jobs=2 >= 1.8x one job; ARS CNF-TI
workers=2 >= 1.6x workers=1. The figures are recorded into results/bench/figures.json after
each part (bench/figures.py; ``--figures`` for another file), from which scripts/bench_table.py
writes the README's bench table.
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
from cnfctl.learners.epochs import steps_per_epoch
from cnfctl.learners.loop import learner, make_vec_env
from cnfctl.schema import parse

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import Figure, figure, record  # noqa: E402 - bench/ is not a package

PPO_POLICIES = ("nn", "cnf_ti", "cnf_n")
#: The targets (ratios of this one run).
PPO_CNF_TI_VS_NN, PPO_NN_VS_BARE, ARS_VS_BARE = 0.8, 0.5, 0.8
STUDY_VS_FLOOR, JOBS_2_VS_1, WORKERS_2_VS_1 = 1.5, 1.8, 1.6
#: The figures file (None: results/bench/figures.json), ``--figures``.
FIGURES: list[Path | None] = [None]


#: ``--override`` values (e.g. a tiny budget for the smoke test), applied to every loop.
EXTRA: list[str] = []


def config(*overrides: str) -> dict:
    cfg = OmegaConf.to_container(compose("train", [*overrides, *EXTRA]), resolve=True)
    parse(cfg)
    return cfg


def bare_env_rate(vec_env, steps: int) -> float:
    """Env steps/s of these envs with zero actions (no policy, no learning), each from a reset."""
    envs = vec_env.envs
    for i, env in enumerate(envs):
        env.reset(seed=i)
    zero = np.zeros(6, dtype=np.float32)
    t0 = time.perf_counter()
    for _ in range(max(1, steps // len(envs))):
        for env in envs:
            env.step(zero)
    return len(envs) * max(1, steps // len(envs)) / (time.perf_counter() - t0)


class Job:
    """A model and its envs, trained epoch by epoch (the code path of `cnfctl train`)."""

    def __init__(self, cfg: dict) -> None:
        self.cfg = parse(cfg)  # the learners read the typed config
        self.algo = learner(self.cfg)
        self.vec_env = make_vec_env(self.cfg)
        self.model = self.algo.build(self.cfg, self.vec_env)
        self.epoch, self.rates, self.bare = 0, [], []

    def epoch_rate(self) -> float:
        self.epoch += 1
        steps0, t0 = self.model.num_timesteps, time.perf_counter()
        self.algo.train_epoch(self.model, self.vec_env, self.cfg, self.epoch)
        rate = (self.model.num_timesteps - steps0) / (time.perf_counter() - t0)
        self.rates.append(rate)
        return rate

    def eval_seconds(self) -> float:
        t0 = time.perf_counter()
        self.algo.evaluate(self.model, self.vec_env, self.cfg)
        return time.perf_counter() - t0


def interleaved(cfgs: dict[str, dict], epochs: int) -> dict[str, Job]:
    """Build every job, then ``epochs`` rounds after one warm-up epoch each: per round and job,
    its bare envs (zero actions) and one timed epoch, back to back, so that machine noise hits
    a loop and its bare environment alike."""
    jobs = {name: Job(cfg) for name, cfg in cfgs.items()}
    for job in jobs.values():
        job.epoch_rate()  # warm-up (numba kernels load, caches fill)
        job.rates.clear()
    for _ in range(epochs):
        for job in jobs.values():
            job.bare.append(bare_env_rate(job.vec_env, 2000))
            job.epoch_rate()
    return jobs


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def loops(epochs: int) -> dict[str, float]:
    """Parts 1 and 2: PPO for the three policies, ARS for CNF-TI, and their bare envs."""
    cfgs = {f"ppo {p}": config(f"policy={p}", "algo=ppo", "train.workers=1") for p in PPO_POLICIES}
    cfgs["ars cnf_ti"] = config("policy=cnf_ti", "algo=ars", "train.workers=1")
    jobs = interleaved(cfgs, epochs)
    print(f"{'loop':12s} {'envs':>5s} {'steps/s':>8s} {'bare env/s':>11s} {'ratio':>6s}")
    out = {}
    for name, job in jobs.items():
        rate, bare = statistics.median(job.rates), statistics.median(job.bare)
        out[name], out[f"{name} bare"] = rate, bare
        print(f"{name:12s} {job.vec_env.num_envs:5d} {rate:8.0f} {bare:11.0f} {rate / bare:6.2f}")
        job.vec_env.close()
    nn, ti = out["ppo nn"], out["ppo cnf_ti"]
    for name, r, target in (
        ("PPO CNF-TI / PPO NN", ti / nn, PPO_CNF_TI_VS_NN),
        ("PPO NN / bare env", nn / out["ppo nn bare"], PPO_NN_VS_BARE),
        ("ARS CNF-TI / bare env", out["ars cnf_ti"] / out["ars cnf_ti bare"], ARS_VS_BARE),
    ):
        print(f"{name} = {r:.2f} (target >= {target:.2f})  {verdict(r >= target)}")
    record("bench/train.py", loop_figures(out), FIGURES[0])
    return out


def loop_figures(out: dict[str, float]) -> list[Figure]:
    """Parts 1 and 2's figures (bench/figures.py) from their env steps/s."""
    nn, ti, ars = out["ppo nn"], out["ppo cnf_ti"], out["ars cnf_ti"]
    nn_bare, ars_bare = out["ppo nn bare"], out["ars cnf_ti bare"]
    return [
        figure(
            "ppo_nn_vs_bare",
            "PPO loop NN vs its bare environment (zero actions, same envs)",
            f"{nn / nn_bare:.2f}× ({nn:,.0f} vs {nn_bare:,.0f} env steps/s)",
            nn / nn_bare,
            at_least=PPO_NN_VS_BARE,
        ),
        figure(
            "ppo_cnf_ti_vs_nn",
            "PPO loop CNF-TI vs PPO NN",
            f"{ti / nn:.2f}× ({ti:,.0f} vs {nn:,.0f} env steps/s)",
            ti / nn,
            at_least=PPO_CNF_TI_VS_NN,
        ),
        figure(
            "ars_cnf_ti_vs_bare",
            "ARS loop CNF-TI vs its bare environment",
            f"{ars / ars_bare:.2f}× ({ars:,.0f} vs {ars_bare:,.0f} env steps/s)",
            ars / ars_bare,
            at_least=ARS_VS_BARE,
        ),
    ]


def study_projection(bare_rate: float | None = None) -> float:
    """Part 3: the projected wall clock [h] of `cnfctl study` (conf/study.yaml) on this machine;
    with ``bare_rate`` (env steps/s of the bare environment, part 2) also its floor: every run's
    env steps at the bare rate, no policy and no learning, which no speed-up of ours goes below;
    the target is on their ratio (recorded as a figure)."""
    from cnfctl.experiments.study import plan as study

    cfg, extra = study.load_config([])
    jobs = int(cfg["launcher"]["jobs"]) if cfg["launcher"]["name"] == "local" else 1
    entries = study.entries(cfg)
    total, print_rows = 0.0, []
    steps = 0
    for e in entries:
        run = study.compose_run(cfg, e, e.seeds[0], extra)
        run["train"]["progress"] = False
        steps += steps_per_epoch(run) * int(run["train"]["epochs"]) * len(e.seeds)
        job = Job(run)
        job.epoch_rate()  # warm-up
        rate = job.epoch_rate()
        evals = int(run["train"]["epochs"]) // int(run["train"]["eval_every"]) + 1
        per_run = steps_per_epoch(run) * int(run["train"]["epochs"]) / rate
        per_run += evals * job.eval_seconds()
        job.vec_env.close()
        total += per_run * len(e.seeds)
        print_rows.append((e.name, len(e.seeds), rate, per_run))
    print(f"{'entry':12s} {'seeds':>5s} {'steps/s':>8s} {'per run':>8s}")
    for name, n, rate, per_run in print_rows:
        print(f"{name:12s} {n:5d} {rate:8.0f} {per_run / 60:6.1f} m")
    table_i = table_i_seconds(cfg, entries)
    hours = (total / jobs + table_i / jobs) / 3600
    runs = sum(len(e.seeds) for e in entries)
    print(
        f"study: {runs} runs, {total / 3600:.2f} h of run time on "
        f"{jobs} parallel job(s) + Table I {table_i / 60:.0f} min -> {hours:.2f} h projected"
    )
    if bare_rate:
        floor = steps / bare_rate / jobs / 3600
        print(
            f"floor: {steps:.3g} env steps at the bare environment's {bare_rate:.0f} env steps/s "
            f"on {jobs} job(s) = {floor:.2f} h (no policy, no learning, no evaluation)"
        )
        r = hours / floor
        print(
            f"study projected / floor = {r:.2f}x (target <= {STUDY_VS_FLOOR:.2f})  "
            f"{verdict(r <= STUDY_VS_FLOOR)}"
        )
        measured = f"{r:.2f}× ({hours:.2f} h projected vs a floor of {floor:.2f} h)"
        label = (
            f"whole study projected ({runs} runs, `launcher.jobs={jobs}`) vs its floor "
            f"({steps:,.0f} env steps at the bare environment's {bare_rate:,.0f} env steps/s)"
        )
        f = figure("study_vs_floor", label, measured, r, at_most=STUDY_VS_FLOOR)
        record("bench/train.py", [f], FIGURES[0])
    return hours


def table_i_seconds(cfg: dict, entries: list) -> float:
    """Table I's episodes (best run: trials per cell; pooled: x every seed) at the rate of one
    deterministic episode, measured here with an untrained CNF-TI (eval-offsets' code path)."""
    from cnfctl.config import load_defaults
    from cnfctl.envs.factory import make_env

    ev = load_defaults("eval_offsets")
    cells = len(ev["offsets"]) * len(ev["directions"])
    episodes = sum(cells * int(ev["trials"]) * (1 + len(e.seeds)) for e in entries)
    run = config("policy=cnf_ti")
    job = Job(run)
    env = make_env(run["env"])
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=0)
    for _ in range(run["env"]["horizon"]):
        action, _ = job.model.predict(obs, deterministic=True)
        obs, *_ = env.step(action)
    per_episode = time.perf_counter() - t0
    env.close()
    job.vec_env.close()
    return episodes * per_episode


def launcher_rate(jobs: int, epochs: int, tmp: Path) -> float:
    """Aggregate env steps/s (from the runs' own per-epoch metrics) of a CNF-TI sweep."""
    from cnfctl.experiments.launch.sweep import run_sweep
    from cnfctl.runs import read_metrics_csv

    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{tmp}/mlflow.db"
    cwd = os.getcwd()
    os.chdir(tmp)
    try:
        launcher = ["launcher=local", f"launcher.jobs={jobs}"] if jobs > 1 else []
        overrides = [f"seed=0..{jobs - 1}", "policy=cnf_ti", "algo=ars", f"train.epochs={epochs}"]
        overrides += ["train.progress=false", f"train.eval_every={epochs + 1}", "train.gif=false"]
        overrides += ["train.workers=1"]
        sweep = run_sweep([*overrides, f"experiment=bench-{jobs}", *launcher], command="bench")
    finally:
        os.chdir(cwd)
    assert all(r.status == "FINISHED" for r in sweep.results), sweep.results
    return sum(
        statistics.median(
            x["env_steps_per_s"] for x in read_metrics_csv(Path(r.run_dir) / "metrics.csv")
        )
        for r in sweep.results
    )


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def busiest_cpu(job: Job) -> float:
    """One timed epoch of ``job``; the CPU seconds of its busiest process (the run's own or a
    worker): what the epoch would take with a free core per process."""
    from cnfctl.envs.workers import RemoteEnv

    remote = {e.worker.process.pid for e in job.vec_env.envs if isinstance(e, RemoteEnv)}
    pids = [os.getpid(), *remote]
    before = [cpu_seconds(p) for p in pids]
    steps0 = job.model.num_timesteps
    job.epoch_rate()
    busiest = max(cpu_seconds(p) - b for p, b in zip(pids, before, strict=True))
    return (job.model.num_timesteps - steps0) / busiest


def workers_side_by_side(epochs: int) -> tuple[float, list[float]]:
    """Part 5: ARS CNF-TI with ``train.workers`` 1 and 2, one warm-up epoch each, then
    ``epochs`` rounds of one timed epoch each (the order swapped every round); the ratio of the
    median rates and every round's ratio; and from the CPU time of each job's busiest process,
    the rate with a free core per process (what the ratio is on a quiet machine, less the
    waits of the lockstep)."""
    jobs = {w: Job(config("policy=cnf_ti", "algo=ars", f"train.workers={w}")) for w in (1, 2)}
    cpu_rates: dict[int, list[float]] = {1: [], 2: []}
    try:
        for job in jobs.values():
            job.epoch_rate()
            job.rates.clear()
        for k in range(epochs):
            for w in (1, 2) if k % 2 == 0 else (2, 1):
                cpu_rates[w].append(busiest_cpu(jobs[w]))
    finally:
        for job in jobs.values():
            job.vec_env.close()
    one, two = (statistics.median(jobs[w].rates) for w in (1, 2))
    rounds = [b / a for a, b in zip(jobs[1].rates, jobs[2].rates, strict=True)]
    print(f"{'ars cnf_ti':12s} {'workers':>7s} {'steps/s':>8s} {'per CPU':>8s}  per epoch")
    for w, job in jobs.items():
        print(
            f"{'':12s} {w:7d} {statistics.median(job.rates):8.0f} "
            f"{statistics.median(cpu_rates[w]):8.0f}  " + " ".join(f"{r:.0f}" for r in job.rates)
        )
    print(
        f"ARS CNF-TI workers=2 / workers=1 = {two / one:.2f}x (per round {min(rounds):.2f}-"
        f"{max(rounds):.2f}; target >= {WORKERS_2_VS_1:.2f})  "
        f"{verdict(two / one >= WORKERS_2_VS_1)}"
    )
    cpu_one, cpu_two = (statistics.median(cpu_rates[w]) for w in (1, 2))
    print(f"  with a free core per process (busiest process's CPU time): {cpu_two / cpu_one:.2f}x")
    measured = (
        f"{two / one:.2f}× ({two:,.0f} vs {one:,.0f} env steps/s; per round {min(rounds):.2f}–"
        f"{max(rounds):.2f}; {cpu_two / cpu_one:.2f}× with a free core per process)"
    )
    label = "one ARS CNF-TI run, `train.workers=2` vs `train.workers=1`"
    f = figure("workers_2_vs_1", label, measured, two / one, at_least=WORKERS_2_VS_1)
    record("bench/train.py", [f], FIGURES[0])
    return two / one, rounds


def jobs_side_by_side(epochs: int) -> float:
    """Part 4: a CNF-TI sweep with ``launcher=local launcher.jobs=2`` against one job alone;
    the ratio of their aggregate env steps/s."""
    with tempfile.TemporaryDirectory() as tmp:
        one, two = launcher_rate(1, epochs, Path(tmp)), launcher_rate(2, epochs, Path(tmp))
    print(
        f"jobs=2 aggregate {two:.0f} vs one job {one:.0f} env steps/s = {two / one:.2f}x "
        f"(target >= {JOBS_2_VS_1:.2f})  {verdict(two / one >= JOBS_2_VS_1)}"
    )
    measured = f"{two / one:.2f}× ({two:,.0f} vs {one:,.0f} env steps/s)"
    label = "`launcher=local launcher.jobs=2` vs one job (aggregate env steps/s)"
    f = figure("jobs_2_vs_1", label, measured, two / one, at_least=JOBS_2_VS_1)
    record("bench/train.py", [f], FIGURES[0])
    return two / one


def load_note() -> str:
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    return f"load average {load:.1f} on {cores} cores" + (
        "  (machine busy: absolute figures are pessimistic, ratios less so)"
        if load > 0.5 * cores
        else ""
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=2, help="timed epochs per loop (default 2)")
    parser.add_argument("--skip-parallel", action="store_true", help="no launcher=local part")
    parser.add_argument("--skip-study", action="store_true", help="no study projection")
    parser.add_argument("--skip-workers", action="store_true", help="no train.workers part")
    parser.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for every loop of part 1-2 (repeatable; e.g. env.horizon=20)",
    )
    parser.add_argument("--figures", type=Path, help="the figures file (results/bench/...)")
    args = parser.parse_args()
    EXTRA.extend(args.override)
    FIGURES[0] = args.figures
    torch.set_num_threads(1)
    torch.distributions.Distribution.set_default_validate_args(False)
    print(f"training loops, {args.epochs} interleaved epochs each after a warm-up; {load_note()}")
    rates = loops(args.epochs)
    if not args.skip_study:
        print(f"\nthe study (conf/study.yaml); {load_note()}")
        study_projection(rates["ars cnf_ti bare"])
    if not args.skip_parallel:
        print(f"\nlauncher=local jobs=2; {load_note()}")
        jobs_side_by_side(max(args.epochs, 3))
    if not args.skip_workers:
        print(f"\none ARS run, train.workers=1 and 2; {load_note()}")
        workers_side_by_side(max(args.epochs, 6))
    return 0


if __name__ == "__main__":
    sys.exit(main())

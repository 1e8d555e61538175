"""The training loop of one run: :func:`train` (docs/experiments.md).

``train(cfg, folder, sink, result)`` takes the run's typed config (a
:class:`~cnfctl.schema.TrainConfig`, :func:`cnfctl.schema.parse` of a composed one) and the run
folder, trains with the learner of
``algo.name`` (:data:`cnfctl.learners.registry.ALGOS`, one :class:`~cnfctl.learners.base.Learner`
each), writes the folder (:class:`cnfctl.runs.RunFolder`) and tells ``sink`` each step
(:mod:`cnfctl.learners.events`). The job every launcher runs,
:func:`cnfctl.experiments.launch.job.train_one`, wraps it with the run's lifecycle in the tracking
store; this module never talks to the store. The config is checked before any run exists, without
torch, by its schema (:func:`cnfctl.schema.parse`).

**Epochs** (:mod:`cnfctl.learners.epochs`): one epoch holds ``train.episodes_per_epoch`` whole
episodes of ``env.horizon`` steps, the environments reset from seeds derived from the run's seed,
the env's index and the epoch, so that a resumed run continues exactly as the uninterrupted one
would. The published budget is 200 epochs x 20 episodes x 250 steps = 10^6 env steps.

**Seeding** (explicit, CleanRL style): the learner is built with ``seed=seed`` (python, numpy and
torch); the env seeds are above; evaluation episode j starts from
``reset(seed=train.eval_seed + j)`` for every run. torch uses ``train.torch_threads`` (default 1)
threads per job: the nets are tiny and the batch is small, so more threads only add contention
between parallel jobs (and change floating-point reduction order).

**Logged per epoch** (metrics with step = env steps, and one row of ``metrics.csv``):
``return_mean``, ``success_rate``, ``final_distance`` and the reward terms (``reward_<term>``,
episode sums) over the epoch's episodes, the learner's own (PPO: ``policy_loss``,
``value_loss``, ``entropy``, ``approx_kl``, ``clip_fraction``, ``explained_variance``, ``std``),
``env_steps_per_s``, ``blowups`` (episodes whose physics blew up: each ends at its last finite
state, so no NaN reaches the learner; counted in ``final.json`` and named on stderr). Every
``train.eval_every`` epochs and at the end: ``eval_success_rate``,
``eval_return``, ``eval_final_distance`` of ``train.eval_episodes`` deterministic (mean-action)
episodes.

**Checkpoints and resume.** Every ``train.checkpoint_every`` epochs, at the end, and when stopped
by SIGTERM/Ctrl-C, the model (with optimizer), the RNG states and the metrics so far are written to
``checkpoints/epoch_XXXX/``, and only then told to the sink (:class:`~cnfctl.learners.events.
Checkpointed` with the rows since the last one): when a killed run is resumed from its last
checkpoint, no epoch is told twice. Training a run whose folder holds a checkpoint continues from
it (``--resume``).

**Status.** FINISHED; KILLED (SIGTERM or Ctrl-C: the run stops after the current update,
checkpoints and ends; a second Ctrl-C aborts at once; :mod:`cnfctl.learners.stop`); REQUEUED (in
a Slurm job at its time limit or requeued, :mod:`cnfctl.experiments.launch.slurm`: the requeued
job resumes it). An exception propagates: the job ends the run FAILED.
"""

from __future__ import annotations

import functools
import signal
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cnfctl import rng, runs, trust
from cnfctl.envs import factory
from cnfctl.envs import workers as env_workers
from cnfctl.errors import ConfigError, first_line
from cnfctl.learners import heldout, registry, safe_load
from cnfctl.learners.base import Learner, Model, Row
from cnfctl.learners.epochs import epoch_seed, steps_per_epoch
from cnfctl.learners.events import Checkpointed, EpochDone, Evaluated, Finished, Sink, Started
from cnfctl.learners.stop import STOP
from cnfctl.runs import RunFolder
from cnfctl.schema import TrainConfig, parse

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "RunResult",
    "epoch_seed",
    "learner",
    "make_vec_env",
    "set_up_process",
    "steps_per_epoch",
    "train",
]

OnEpoch = Callable[[dict[str, Any]], bool]


@dataclass
class RunResult:
    """How one run ended (what the launchers collect and the summary table shows)."""

    run_id: str
    policy: str
    seed: int
    status: str  # FINISHED | FAILED | KILLED (REQUEUED: only inside a requeued Slurm job)
    epochs: int = 0
    env_steps: int = 0
    eval_success_rate: float | None = None
    eval_return: float | None = None
    wall_clock_s: float = 0.0
    run_dir: str = ""
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ----------------------------------------------------------------------------- the loop


def train(
    cfg: TrainConfig | Mapping[str, Any],
    folder: RunFolder,
    sink: Sink,
    result: RunResult,
    bar_at: tuple[int | None, str | None] = (None, None),
    on_epoch: OnEpoch | None = None,
) -> None:
    """The training loop of one run in ``folder``: build the envs and the model (or resume from
    the folder's last good checkpoint), train epoch by epoch, evaluate, checkpoint, and save the
    final model; every step is told to ``sink`` (:mod:`cnfctl.learners.events`) and ``result``
    says how far it got. ``bar_at`` is the progress bar's row and first words; ``on_epoch``
    (optional) is called with a copy of each epoch's metrics row, and if it returns True the run
    stops there (checkpoint, status KILLED), e.g. an Optuna trial being pruned. A config handed
    as a mapping is typed first (:func:`cnfctl.schema.parse`; a typed one is only checked)."""
    t_start, cfg = time.perf_counter(), parse(cfg)
    t = cfg.train
    epochs = t.epochs
    algo = learner(cfg)
    vec_env = make_vec_env(cfg)
    try:
        run = _start(cfg, result.run_id, folder, algo, vec_env, sink)
        run.t_start = t_start
        result.epochs, result.env_steps = run.epoch, int(run.model.num_timesteps)
        bar = _progress_bar(cfg, run.epoch, *bar_at)
        while run.epoch < epochs and not STOP.requested():
            row = algo.train_epoch(run.model, vec_env, cfg, run.epoch + 1)
            if row is None:  # rollout stopped by a signal
                break
            run.epoch += 1
            run.rng = rng.rng_state()
            if run.epoch % t.eval_every == 0 or run.epoch == epochs:
                metrics = algo.evaluate(run.model, vec_env, cfg)
                row.update(metrics)
                sink(Evaluated(run.epoch, dict(metrics)))
            row["wall_clock_s"] = run.wall_clock()
            run.rows.append(row)
            sink(EpochDone(run.epoch, dict(row)))
            result.epochs, result.env_steps = run.epoch, int(run.model.num_timesteps)
            bar.set_postfix(_bar_postfix(run.rows), refresh=False)
            bar.update(1)  # draws the bar with this epoch's postfix
            if run.epoch % t.checkpoint_every == 0 or run.epoch == epochs:
                run.checkpoint()
            if on_epoch is not None and on_epoch(dict(row)):
                break  # stopped by the caller (e.g. a pruned trial): ends KILLED below
        bar.close()
        if run.epoch > run.last_saved:  # stopped between checkpoints: keep what was done
            run.checkpoint()
        _finish(cfg, run, result)
    finally:
        vec_env.close()


# ----------------------------------------------------------------------------- its parts


@dataclass
class _Run:
    """A run in progress: its model, epoch rows and what reached the checkpoints and the sink."""

    run_id: str
    folder: RunFolder
    algo: Learner
    model: Model
    rows: list[Row]
    epoch: int
    wall_before: float  # wall clock of the sittings before this one [s]
    sink: Sink
    rng: dict[str, Any] = field(default_factory=rng.rng_state)  # at the end of the last epoch
    t_start: float = field(default_factory=time.perf_counter)
    told: int = 0  # rows sent with a checkpoint (or restored from one)
    last_saved: int = 0  # epoch of the last checkpoint

    def __post_init__(self) -> None:
        self.told, self.last_saved = len(self.rows), self.epoch

    def wall_clock(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    def checkpoint(self) -> None:
        """Checkpoint the current epoch (and the folder's metrics.csv), then tell the sink."""
        state = {
            "env_steps": int(self.model.num_timesteps),
            "wall_clock_s": self.wall_clock(),
            "run_id": self.run_id,
        }
        saver = _Saver(self.algo, self.model)
        path = self.folder.save_checkpoint(self.epoch, saver, state, self.rng, self.rows)
        self.last_saved = self.epoch
        self.sink(Checkpointed(self.epoch, path, [dict(r) for r in self.rows[self.told :]]))
        self.told = len(self.rows)


@dataclass
class _Saver:
    """``model.save(path)`` through the learner's own ``save`` (what a checkpoint calls)."""

    algo: Learner
    model: Model

    def save(self, path: Path) -> None:
        self.algo.save(self.model, path)


def _start(
    cfg: TrainConfig, run_id: str, folder: RunFolder, algo: Learner, vec_env: VecEnv, sink: Sink
) -> _Run:
    """A fresh model, or the last good checkpoint of the run folder with its RNG states and
    rows (which the sink gets with :class:`Started`, to track those it does not have yet)."""
    restored = _restore(folder, run_id, algo, vec_env, cfg)
    if restored is None:
        sink(Started([]))
        return _Run(run_id, folder, algo, algo.build(cfg, vec_env), [], 0, 0.0, sink)
    state, states, rows, model = restored
    rng.set_rng_state(states)
    model.num_timesteps = int(state["env_steps"])
    sink(Started([dict(r) for r in rows]))
    epoch, wall = int(state["epoch"]), float(state["wall_clock_s"])
    return _Run(run_id, folder, algo, model, rows, epoch, wall, sink)


def _restore(
    folder: RunFolder, run_id: str, algo: Learner, vec_env: VecEnv, cfg: TrainConfig
) -> tuple[dict[str, Any], dict[str, Any], list[Row], Model] | None:
    """``(state, rng, rows, model)`` of the newest checkpoint that loads, None if there is none;
    a damaged checkpoint is named on stderr and the one before it is tried (the damaged folder
    is left as it is, and replaced when the run reaches its epoch again)."""
    damaged = []
    for ckpt in runs.checkpoints(folder.checkpoints):
        try:
            state, states, rows = runs.load_checkpoint(ckpt)
            safe_load.check_resumable(runs.checkpoint_model(ckpt), algo.resume_state)
            model = algo.load(runs.checkpoint_model(ckpt), vec_env, cfg)
        except trust.Untrusted:  # not damaged: refused, and so is every older one
            raise
        except Exception as exc:  # noqa: BLE001 - any damage: fall back to the one before
            damaged.append(ckpt.name)
            why = (
                first_line(exc)
                if isinstance(exc, ConfigError)
                else (f"checkpoint {ckpt} is damaged ({type(exc).__name__}: {first_line(exc)})")
            )
            print(f"run {run_id}: {why}", file=sys.stderr)
            continue
        if damaged:
            print(
                f"run {run_id}: resuming from {ckpt.name} instead of the damaged "
                f"{', '.join(damaged)}",
                file=sys.stderr,
            )
        return state, states, rows, model
    if damaged:
        print(f"run {run_id}: no usable checkpoint; starting it over", file=sys.stderr)
    return None


def _finish(cfg: TrainConfig, run: _Run, result: RunResult) -> None:
    """Record how the run ended; a complete run saves ``model.zip`` and ``final.json``."""
    wall = run.wall_clock()
    evals = [r for r in run.rows if "eval_success_rate" in r]
    blowups = _count_blowups(run)
    result.wall_clock_s = wall
    if evals:
        result.eval_success_rate = evals[-1]["eval_success_rate"]
        result.eval_return = evals[-1]["eval_return"]
    steps = int(run.model.num_timesteps)
    if run.epoch < cfg.train.epochs:
        if STOP.requeue and STOP.signum:
            result.status = "REQUEUED"
            result.message = (
                f"{STOP.requeue} at epoch {run.epoch}: checkpointed, the job resumes it"
            )
        else:
            result.status = "KILLED"
            result.message = (
                f"stopped by {signal.Signals(STOP.signum).name} at epoch {run.epoch}"
                if STOP.signum
                else f"stopped at epoch {run.epoch}"
            )
        run.sink(Finished(result.status, run.epoch, steps, wall, blowups, [run.folder.metrics]))
        return
    run.algo.finalize(run.model)
    run.algo.save(run.model, run.folder.model)
    train_s = sum(r["rollout_s"] + r["update_s"] for r in run.rows)
    final = {
        "run_id": run.run_id,
        "policy": cfg.policy.name,
        "algo": run.algo.name,
        "seed": cfg.seed,
        "epochs": run.epoch,
        "env_steps": steps,
        "wall_clock_s": wall,
        "env_steps_per_s": steps / train_s if train_s > 0 else None,
        "eval_success_rate": result.eval_success_rate,
        "eval_return": result.eval_return,
        "blowups": blowups,
        **_heldout(cfg, run.model),
    }
    run.folder.write_final(final)
    result.status = "FINISHED"
    f = run.folder
    files = [f.metrics, f.final, f.model, f.command]
    metrics = heldout_metrics(final)
    run.sink(Finished("FINISHED", run.epoch, steps, wall, blowups, files, metrics, run.model))


def _heldout(cfg: TrainConfig, model: Any) -> dict[str, Any]:
    """The precise final evaluation: ``model`` on the held-out starts (``train.heldout_*``; a
    config saved before they existed has them from :func:`cnfctl.config.completed`)."""
    n = min(heldout.LOCKSTEP, cfg.train.heldout_episodes)
    envs = [factory.make_env(cfg.env) for _ in range(n)]
    try:
        return heldout.summary(heldout.evaluate_heldout(model, envs, cfg.train))
    finally:
        for env in envs:
            env.close()


def heldout_metrics(final: dict[str, Any]) -> dict[str, float]:
    """The metrics of a held-out evaluation: rate, episodes, interval bounds (final.json's
    names; MLflow logs the rate as ``heldout_success``, :data:`cnfctl.tracking.MLFLOW_NAMES`)."""
    lo, hi = final["heldout_ci95"]
    return {
        "heldout_success_rate": float(final["heldout_success_rate"]),
        "heldout_episodes": float(final["heldout_episodes"]),
        "heldout_ci95_low": float(lo),
        "heldout_ci95_high": float(hi),
    }


def _count_blowups(run: _Run) -> int:
    """The training episodes whose physics blew up (metric ``blowups`` of the epochs), named on
    stderr if there were any; returns how many."""
    n = sum(int(v) for r in run.rows if (v := r.get("blowups")) is not None and v == v)
    if n:
        print(
            f"run {run.run_id}: the physics blew up in {n} training episode(s) (metric blowups); "
            "each ended at its last finite state, no NaN reached the update",
            file=sys.stderr,
        )
    return n


def set_up_process(cfg: TrainConfig | Mapping[str, Any], folder: RunFolder) -> None:
    """torch's threads of this job, and the run folder with its ``config.yaml`` (``cfg`` as it
    is handed: typed, or the mapping it was parsed from)."""
    import torch

    torch.set_num_threads(parse(cfg).train.torch_threads)
    torch.distributions.Distribution.set_default_validate_args(False)
    folder.create(cfg)


def _bar_postfix(rows: list[Row]) -> dict[str, str]:
    """What the bar shows after an epoch: that epoch's training return and success rate, and
    the latest deterministic evaluation's success rate (``eval``)."""
    row = rows[-1]
    out = {"ret": f"{row['return_mean']:.1f}", "succ": f"{row['success_rate']:.2f}"}
    evals = [r for r in rows if "eval_success_rate" in r]
    if evals:
        out["eval"] = f"{evals[-1]['eval_success_rate']:.2f}"
    return out


def _progress_bar(
    cfg: TrainConfig, epoch: int, position: int | None, desc: str | None = None
) -> Any:
    from tqdm.auto import tqdm

    name = f"{cfg.policy.name} s{cfg.seed}"
    return tqdm(
        total=cfg.train.epochs,
        initial=epoch,
        position=position,
        leave=position in (None, 0),
        desc=f"{desc}: {name}" if desc else name,
        unit="epoch",
        file=sys.stderr,
        disable=not cfg.train.progress,
        dynamic_ncols=True,
        mininterval=0.5,
    )


# ----------------------------------------------------------------------------- the learner


def learner(cfg: TrainConfig | Mapping[str, Any]) -> Learner:
    """The learner of ``algo.name`` (:data:`cnfctl.learners.registry.ALGOS`)."""
    return registry.of(parse(cfg))


def make_vec_env(cfg: TrainConfig | Mapping[str, Any]) -> VecEnv:
    """The learner's environments, stepped in lockstep, each as the learner sees it
    (``wrap_env``): in this process, or over ``train.workers`` processes
    (:mod:`cnfctl.envs.workers`; a config saved before that key existed has one, from
    :func:`cnfctl.config.completed`). A config handed as a mapping is typed first."""
    cfg = parse(cfg)
    n = learner(cfg).n_envs(cfg)
    workers = env_workers.count(cfg.train.workers, cfg.launcher, n)
    return factory.make_vec_env(functools.partial(learner_env, cfg), n, workers)


def learner_env(cfg: TrainConfig) -> Any:
    """One environment of the run, as its learner sees it (what a worker process builds)."""
    return learner(cfg).wrap_env(cfg, factory.make_env(cfg.env))

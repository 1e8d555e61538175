"""One training run: :func:`train_one` is the job every launcher runs (docs/experiments.md).

``train_one(cfg, run_id)`` takes a resolved config (a plain dict, e.g. from
``cnfctl.config.compose("train", overrides)``) and the id of a tracked run that already exists
(:mod:`cnfctl.experiments.launch` creates it), trains, and returns a :class:`RunResult`. It is a
plain function of its arguments, so the serial, local and Slurm launchers run the same code, and
a test can call it directly. The learner is ``algo.name``: PPO (:mod:`cnfctl.learners.ppo`) or
parameter-space search (:mod:`cnfctl.learners.ars`), docs/learning.md.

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
``checkpoints/epoch_XXXX/``. Metrics reach the tracking store right after each checkpoint, never
ahead of it: when a killed run is resumed from its last checkpoint, no epoch is logged twice.
Calling ``train_one`` on a run whose folder holds a checkpoint continues from it (``--resume``).

**Status.** FINISHED; FAILED (exception; traceback in ``error.txt`` and the tag
``cnfctl.error``); KILLED (SIGTERM or Ctrl-C: the run stops after the current update, checkpoints
and ends; a second Ctrl-C aborts at once; :mod:`cnfctl.learners.stop`). In a Slurm job at its
time limit or requeued (:mod:`cnfctl.experiments.slurm`) the run checkpoints the same way and
goes back to SCHEDULED (RunResult status REQUEUED): the requeued job resumes it.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from cnfctl import runs, tracking
from cnfctl.envs import factory
from cnfctl.errors import ConfigError, first_line, is_int, require
from cnfctl.learners import heldout
from cnfctl.learners.epochs import epoch_seed, steps_per_epoch
from cnfctl.learners.stop import STOP, graceful_stop

__all__ = [
    "ALGOS",
    "RunResult",
    "epoch_seed",
    "learner",
    "make_vec_env",
    "steps_per_epoch",
    "train_one",
    "validate",
]

#: ``algo.name`` values (conf/algo/): PPO, or parameter-space search (ARS).
ALGOS = ("ppo", "ars", "cma")
#: ``train.*`` keys that must be positive integers.
POSITIVE_TRAIN_KEYS = (
    "epochs",
    "episodes_per_epoch",
    "checkpoint_every",
    "eval_every",
    "eval_episodes",
    "torch_threads",
    "gif_frames",
)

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


# ----------------------------------------------------------------------------- the job


def train_one(
    cfg: dict[str, Any],
    run_id: str,
    position: int | None = None,
    on_epoch: OnEpoch | None = None,
    desc: str | None = None,
) -> RunResult:
    """Train one configuration into the existing tracked run ``run_id``; return how it ended.

    ``position`` is the row of this run's progress bar (parallel launchers give one per worker),
    ``desc`` what its bar says first (a sweep's ``run k/N``).
    If the run folder holds a checkpoint, training continues from the last one.
    ``on_epoch`` (optional) is called with a copy of each epoch's metrics row; if it returns True
    the run stops there (checkpoint, status KILLED), e.g. an Optuna trial being pruned.
    """
    validate(cfg)
    folder = runs.run_dir(cfg, run_id)
    result = RunResult(run_id, str(cfg["policy"]["name"]), int(cfg["seed"]), "FAILED")
    result.run_dir = str(folder)
    uri = cfg["tracking"]["uri"]
    if not tracking.store_exists(uri):  # the launcher created it: it was deleted since
        raise tracking.TrackingError(
            f"the tracking store {uri} does not exist (deleted?); run {run_id} not started"
        )
    tracking.configure(uri, cfg["tracking"].get("artifact_root"))
    if STOP.requested() and STOP.requeue:  # requeued before it started: nothing to save
        result.status, result.message = "REQUEUED", f"{STOP.requeue} before it started"
        _requeued(run_id, result.message)
        return result
    if STOP.requested():  # a sweep that is stopping handed us a job: do not start it
        tracking.mark_not_started(run_id)
        result.status, result.message = "KILLED", "stopped before it started"
        return result
    _set_up_process(cfg, folder)
    tracking.claim_run(run_id, folder)
    try:
        with graceful_stop():
            _train(cfg, run_id, folder, result, (position, desc), on_epoch)
    except KeyboardInterrupt:
        result.status, result.message = "KILLED", "aborted (second Ctrl-C), no final checkpoint"
        with contextlib.suppress(Exception):
            tracking.terminate(run_id, "KILLED")
        raise
    except tracking.TrackingError as exc:  # the store is gone: the run folder is what is left
        _failed(run_id, folder, result, exc)
        raise
    except Exception as exc:  # noqa: BLE001 - any failure ends the run FAILED, the sweep goes on
        _failed(run_id, folder, result, exc)
        return result
    if result.status == "REQUEUED":  # the requeued job resumes this run: it has not ended
        _requeued(run_id, result.message)
        return result
    tracking.terminate(run_id, result.status)
    return result


def _train(
    cfg: dict[str, Any],
    run_id: str,
    folder: Path,
    result: RunResult,
    bar_at: tuple[int | None, str | None],
    on_epoch: OnEpoch | None,
) -> None:
    """The training loop: build the envs and the model (or resume), train epoch by epoch,
    evaluate, checkpoint, and save the final model."""
    t_start, t = time.perf_counter(), cfg["train"]
    epochs = int(t["epochs"])
    algo = learner(cfg)
    vec_env = make_vec_env(cfg)
    try:
        run = _start(cfg, run_id, folder, algo, vec_env)
        run.t_start = t_start
        result.epochs, result.env_steps = run.epoch, int(run.model.num_timesteps)
        bar = _progress_bar(cfg, run.epoch, *bar_at)
        while run.epoch < epochs and not STOP.requested():
            row = algo.train_epoch(run.model, vec_env, cfg, run.epoch + 1)
            if row is None:  # rollout stopped by a signal
                break
            run.epoch += 1
            run.rng = runs.rng_state()
            if run.epoch % t["eval_every"] == 0 or run.epoch == epochs:
                row.update(algo.evaluate_model(run.model, vec_env, cfg))
            row["wall_clock_s"] = run.wall_clock()
            run.rows.append(row)
            result.epochs, result.env_steps = run.epoch, int(run.model.num_timesteps)
            bar.set_postfix(_bar_postfix(run.rows), refresh=False)
            bar.update(1)  # draws the bar with this epoch's postfix
            if run.epoch % t["checkpoint_every"] == 0 or run.epoch == epochs:
                run.checkpoint()
            if on_epoch is not None and on_epoch(dict(row)):
                break  # stopped by the caller (e.g. a pruned trial): ends KILLED below
        bar.close()
        if run.epoch > run.last_saved:  # stopped between checkpoints: keep what was done
            run.checkpoint()
        _finish(cfg, run, algo, result)
    finally:
        vec_env.close()


# ----------------------------------------------------------------------------- its parts


@dataclass
class _Run:
    """A run in progress: its model, epoch rows and what reached the checkpoints and the store."""

    run_id: str
    folder: Path
    model: Any
    rows: list[dict[str, Any]]
    epoch: int
    wall_before: float  # wall clock of the sittings before this one [s]
    rng: dict[str, Any] = field(default_factory=runs.rng_state)  # at the end of the last epoch
    t_start: float = field(default_factory=time.perf_counter)
    flushed: int = 0  # rows logged to the store
    last_saved: int = 0  # epoch of the last checkpoint
    logged: set[int] = field(default_factory=set)  # env steps of the rows the store had at start

    def __post_init__(self) -> None:
        self.flushed, self.last_saved = len(self.rows), self.epoch

    def wall_clock(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    def checkpoint(self) -> None:
        """Checkpoint the current epoch, then log the rows the store does not have yet."""
        state = {
            "env_steps": int(self.model.num_timesteps),
            "wall_clock_s": self.wall_clock(),
            "run_id": self.run_id,
        }
        ckpt = self.folder / "checkpoints"
        path = runs.save_checkpoint(ckpt, self.epoch, self.model, state, self.rng, self.rows)
        runs.write_metrics_csv(self.folder / "metrics.csv", self.rows)  # the folder first
        self.last_saved = self.epoch
        tracking.log_artifact(self.run_id, path, f"checkpoints/{path.name}")
        new = [r for r in self.rows[self.flushed :] if int(r["env_steps"]) not in self.logged]
        tracking.log_rows(self.run_id, new)
        self.flushed = len(self.rows)


def _start(cfg: dict[str, Any], run_id: str, folder: Path, algo: Any, vec_env: Any) -> _Run:
    """A fresh model, or the last good checkpoint of the run folder with its RNG states and rows
    (logging the rows a killed run did not flush to the store). Rows the store has already are
    never logged again, also those of the epochs redone after a damaged checkpoint."""
    done = tracking.logged_steps(run_id)
    restored = _restore(folder / "checkpoints", run_id, algo, vec_env, cfg)
    if restored is None:
        tracking.log_artifact(run_id, folder / "config.yaml")
        tracking.log_artifact(run_id, folder / "command.txt")
        run = _Run(run_id, folder, algo.build_model(cfg, vec_env), [], 0, 0.0)
        run.logged = done
        return run
    state, rng, rows, model = restored
    runs.set_rng_state(rng)
    model.num_timesteps = int(state["env_steps"])
    tracking.log_rows(run_id, [r for r in rows if int(r["env_steps"]) not in done])
    run = _Run(run_id, folder, model, rows, int(state["epoch"]), float(state["wall_clock_s"]))
    run.logged = done
    return run


def _restore(ckpts: Path, run_id: str, algo: Any, vec_env: Any, cfg: dict[str, Any]) -> Any:
    """``(state, rng, rows, model)`` of the newest checkpoint that loads, None if there is none;
    a damaged checkpoint is named on stderr and the one before it is tried (the damaged folder
    is left as it is, and replaced when the run reaches its epoch again)."""
    damaged = []
    for ckpt in runs.checkpoints(ckpts):
        try:
            state, rng, rows = runs.load_checkpoint(ckpt)
            model = algo.load_model(ckpt / "model.zip", vec_env, cfg)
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
        return state, rng, rows, model
    if damaged:
        print(f"run {run_id}: no usable checkpoint; starting it over", file=sys.stderr)
    return None


def _finish(cfg: dict[str, Any], run: _Run, algo: Any, result: RunResult) -> None:
    """Record how the run ended; a complete run saves ``model.zip`` and ``final.json``."""
    wall = run.wall_clock()
    evals = [r for r in run.rows if "eval_success_rate" in r]
    blowups = _flag_blowups(run)
    result.wall_clock_s = wall
    if evals:
        result.eval_success_rate = evals[-1]["eval_success_rate"]
        result.eval_return = evals[-1]["eval_return"]
    if run.epoch < int(cfg["train"]["epochs"]) and STOP.requeue and STOP.signum:
        result.status = "REQUEUED"
        result.message = f"{STOP.requeue} at epoch {run.epoch}: checkpointed, the job resumes it"
        tracking.log_artifact(run.run_id, run.folder / "metrics.csv")
        return
    if run.epoch < int(cfg["train"]["epochs"]):
        result.status = "KILLED"
        result.message = (
            f"stopped by {signal.Signals(STOP.signum).name} at epoch {run.epoch}"
            if STOP.signum
            else f"stopped at epoch {run.epoch}"
        )
        tracking.log_artifact(run.run_id, run.folder / "metrics.csv")
        return
    model = run.model
    algo.finalize(model)
    model.save(run.folder / "model.zip")
    train_s = sum(r["rollout_s"] + r["update_s"] for r in run.rows)
    final = {
        "run_id": run.run_id,
        "policy": cfg["policy"]["name"],
        "algo": cfg["algo"]["name"],
        "seed": int(cfg["seed"]),
        "epochs": run.epoch,
        "env_steps": int(model.num_timesteps),
        "wall_clock_s": wall,
        "env_steps_per_s": model.num_timesteps / train_s if train_s > 0 else None,
        "eval_success_rate": result.eval_success_rate,
        "eval_return": result.eval_return,
        "blowups": blowups,
        **_heldout(cfg, model),
    }
    runs.write_json(run.folder / "final.json", final)
    for name in ("metrics.csv", "final.json", "model.zip", "command.txt"):
        tracking.log_artifact(run.run_id, run.folder / name)
    tracking.log_metrics(run.run_id, {"wall_clock_total_s": wall}, step=int(model.num_timesteps))
    tracking.log_metrics(run.run_id, heldout_metrics(final), step=int(model.num_timesteps))
    result.status = "FINISHED"


def _heldout(cfg: dict[str, Any], model: Any) -> dict[str, Any]:
    """The precise final evaluation: ``model`` on the held-out starts (``train.heldout_*``; a
    config saved before they existed takes them from ``conf/train/default.yaml``)."""
    train = heldout_train(cfg["train"])
    n = min(heldout.LOCKSTEP, int(train["heldout_episodes"]))
    envs = [factory.make_env(cfg["env"]) for _ in range(n)]
    try:
        return heldout.summary(heldout.evaluate_heldout(model, envs, train))
    finally:
        for env in envs:
            env.close()


def heldout_train(train: dict[str, Any]) -> dict[str, Any]:
    """``train`` with the ``heldout_*`` keys of ``conf/train/default.yaml`` where it has none
    (a run configured before they existed)."""
    from omegaconf import OmegaConf

    from cnfctl.config import CONF_DIR

    defaults = OmegaConf.load(CONF_DIR / "train" / "default.yaml")
    return {**{k: defaults[k] for k in ("heldout_episodes", "heldout_seed")}, **train}


def heldout_metrics(final: dict[str, Any]) -> dict[str, float]:
    """The MLflow metrics of a held-out evaluation: rate, episodes, interval bounds."""
    lo, hi = final["heldout_ci95"]
    return {
        "heldout_success_rate": float(final["heldout_success_rate"]),
        "heldout_episodes": float(final["heldout_episodes"]),
        "heldout_ci95_low": float(lo),
        "heldout_ci95_high": float(hi),
    }


def _flag_blowups(run: _Run) -> int:
    """The training episodes whose physics blew up (metric ``blowups`` of the epochs): named on
    stderr and in the tag ``cnfctl.blowups`` if there were any; returns how many."""
    n = sum(int(v) for r in run.rows if (v := r.get("blowups")) is not None and v == v)
    if n:
        tracking.set_tags(run.run_id, {"cnfctl.blowups": n})
        print(
            f"run {run.run_id}: the physics blew up in {n} training episode(s) (metric blowups); "
            "each ended at its last finite state, no NaN reached the update",
            file=sys.stderr,
        )
    return n


def _requeued(run_id: str, message: str) -> None:
    """A run whose Slurm job was requeued goes back to SCHEDULED (tags ``cnfctl.requeues``,
    ``cnfctl.note``); the requeued job resumes it."""
    run = tracking.get_run(run_id)
    n = int(run.data.tags.get("cnfctl.requeues", "0")) + 1 if run is not None else 1
    tracking.set_tags(run_id, {"cnfctl.requeues": str(n), "cnfctl.note": message})
    tracking.set_status(run_id, "SCHEDULED")


def _set_up_process(cfg: dict[str, Any], folder: Path) -> None:
    """torch's threads of this job, and the run folder with its ``config.yaml``."""
    import torch

    torch.set_num_threads(int(cfg["train"]["torch_threads"]))
    torch.distributions.Distribution.set_default_validate_args(False)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / "config.yaml").exists():
        from omegaconf import OmegaConf

        (folder / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(cfg)))


def _failed(run_id: str, folder: Path, result: RunResult, exc: Exception) -> None:
    """End a run that raised: ``error.txt`` (traceback), tag ``cnfctl.error``, status FAILED."""
    runs.write_error(folder, traceback.format_exc())  # none if the disk is full
    result.status = "FAILED"
    result.message = runs.failure_message(exc, folder)
    with contextlib.suppress(Exception):
        tracking.set_tags(run_id, {"cnfctl.error": result.message})
        tracking.log_artifact(run_id, folder / "error.txt")
        tracking.log_artifact(run_id, folder / "metrics.csv")
    with contextlib.suppress(Exception):
        tracking.terminate(run_id, "FAILED")


def _bar_postfix(rows: list[dict[str, Any]]) -> dict[str, str]:
    """What the bar shows after an epoch: that epoch's training return and success rate, and
    the latest deterministic evaluation's success rate (``eval``)."""
    row = rows[-1]
    out = {"ret": f"{row['return_mean']:.1f}", "succ": f"{row['success_rate']:.2f}"}
    evals = [r for r in rows if "eval_success_rate" in r]
    if evals:
        out["eval"] = f"{evals[-1]['eval_success_rate']:.2f}"
    return out


def _progress_bar(
    cfg: dict[str, Any], epoch: int, position: int | None, desc: str | None = None
) -> Any:
    from tqdm.auto import tqdm

    name = f"{cfg['policy']['name']} s{cfg['seed']}"
    return tqdm(
        total=int(cfg["train"]["epochs"]),
        initial=epoch,
        position=position,
        leave=position in (None, 0),
        desc=f"{desc}: {name}" if desc else name,
        unit="epoch",
        file=sys.stderr,
        disable=not cfg["train"]["progress"],
        dynamic_ncols=True,
        mininterval=0.5,
    )


# ----------------------------------------------------------------------------- configuration


def validate(cfg: dict[str, Any]) -> None:
    """Check a resolved training config; a one-line ConfigError at the first problem.

    Each group is checked by its owner: ``seed`` and ``train.*`` here, ``env.*`` by the
    environment, ``policy.*``, ``flow.*`` and ``controller.*`` by the policies
    (:func:`cnfctl.learners.policies.validate`), ``algo.*`` by the learner of ``algo.name``.
    """
    from cnfctl.learners import policies

    seed = cfg["seed"]
    require(
        is_int(seed) and seed >= 0,
        f"seed={seed!r} must be a non-negative integer (sweep: seed=0..9)",
    )
    exp = cfg["experiment"]
    require(
        isinstance(exp, str) and exp.strip() != "",
        f"experiment={exp!r} must be a name (the MLflow experiment; run folders go to "
        "<train.out>/<experiment>/), e.g. experiment=train",
    )
    t = cfg["train"]
    for key in POSITIVE_TRAIN_KEYS:
        require(is_int(t[key]) and t[key] > 0, f"train.{key}={t[key]!r} must be a positive integer")
    require(
        is_int(t["eval_seed"]) and t["eval_seed"] >= 0,
        f"train.eval_seed={t['eval_seed']!r} must be a non-negative integer",
    )
    require(isinstance(t["gif"], bool), f"train.gif={t['gif']!r} must be true or false")
    heldout.validate_heldout(heldout_train(t))
    factory.validate(cfg["env"])
    policies.validate(cfg)
    name = cfg["algo"].get("name")
    require(name in ALGOS, f"algo.name={name!r} is unknown (choose from: {', '.join(ALGOS)})")
    learner(cfg).validate(cfg)


def learner(cfg: dict[str, Any]) -> Any:
    """The learner module of ``algo.name``: :mod:`cnfctl.learners.ppo` or
    :mod:`cnfctl.learners.ars`. Both provide ``validate``, ``n_envs``, ``wrap_env``,
    ``build_model``, ``load_model``, ``train_epoch``, ``evaluate_model`` and ``finalize``."""
    name = cfg["algo"]["name"]
    if name == "ars":
        from cnfctl.learners import ars

        return ars
    if name == "cma":
        from cnfctl.learners import cma

        return cma
    from cnfctl.learners import ppo

    return ppo


def make_vec_env(cfg: dict[str, Any]) -> Any:
    """The learner's environments (PPO: ``train.n_envs``), stepped in lockstep in this process,
    each as the learner sees it (``wrap_env``)."""
    algo = learner(cfg)
    return factory.make_vec_env(
        lambda: algo.wrap_env(cfg, factory.make_env(cfg["env"])), algo.n_envs(cfg)
    )

"""One PPO training run (SPEC §6): :func:`train_one` is the job every launcher runs.

``train_one(cfg, run_id)`` takes a resolved config (a plain dict, e.g. from
``cnfctl.config.compose("train", overrides)``) and the id of an MLflow run that already exists
(:mod:`cnfctl.launch` creates it), trains, and returns a :class:`RunResult`. It is a plain function
of its arguments, so the serial, local and Slurm launchers run the same code, and a test can call
it directly.

**Epochs.** One epoch = one PPO rollout + update of ``train.episodes_per_epoch * env.horizon`` env
steps, collected by ``train.n_envs`` environments in lockstep (SB3 ``n_steps`` = that / n_envs).
Every epoch holds whole episodes: the environments are reset at its start with seeds derived from
``(seed * 1000 + i, epoch)`` (env i), so an epoch depends only on the model, the RNG state and
its number — which is what makes a resumed run continue exactly as the uninterrupted one would.
The published budget is 200 epochs x 20 episodes x 250 steps = 10^6 env steps.

**Seeding** (explicit, CleanRL style): ``PPO(seed=seed)`` seeds python, numpy and torch; the env
seeds are above; evaluation episode j starts from ``reset(seed=train.eval_seed + j)`` for every
run. torch uses ``train.torch_threads`` (default 1) threads per job: the nets are tiny and the
batch is ``n_envs``, so more threads only add contention between parallel jobs (and change
floating-point reduction order).

**Logged per epoch** (MLflow metrics, step = env steps; and one row of ``metrics.csv``):
``return_mean``, ``success_rate``, ``final_distance`` and the reward terms (``reward_<term>``,
episode sums) over the epoch's episodes; PPO's ``policy_loss``, ``value_loss``, ``entropy``,
``approx_kl``, ``clip_fraction``, ``explained_variance``; the learned ``std`` (mean over action
components); ``env_steps_per_s`` (collection + update). Every ``train.eval_every`` epochs and at
the end: ``eval_success_rate``, ``eval_return``, ``eval_final_distance`` of
``train.eval_episodes`` deterministic (mean-action) episodes.

**Checkpoints and resume.** Every ``train.checkpoint_every`` epochs, at the end, and when stopped
by SIGTERM/Ctrl-C, the model (with optimizer), the RNG states and the metrics so far are written to
``checkpoints/epoch_XXXX/``. MLflow metrics are flushed right after each checkpoint, never ahead of
it: when a killed run is resumed from its last checkpoint, no epoch is logged twice. Calling
``train_one`` on a run whose folder holds a checkpoint continues from it (that is ``--resume``).

**Status.** FINISHED; FAILED (exception; traceback in ``error.txt`` and the tag
``cnfctl.error``); KILLED (SIGTERM or Ctrl-C: the run stops after the current update, checkpoints
and ends; a second Ctrl-C aborts at once).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl import runs
from cnfctl.config import require

TERMINAL = ("FINISHED", "FAILED", "KILLED")
#: ``policy.kind`` values whose Gaussian mean is a CNF controller.
CNF_KINDS = ("cnf_n", "cnf_ti")
#: ``policy.kind`` values (cnfctl.policies implements them).
POLICY_KINDS = (*CNF_KINDS, "mlp")
#: Activation names of ``policy.activation`` / ``algo.value_activation``.
ACTIVATION_NAMES = ("relu", "tanh", "elu", "selu")
#: What gSDE's noise depends on (``algo.sde_features``, see :mod:`cnfctl.policies`).
SDE_FEATURES = ("latent", "relative")
#: ``algo.name`` values (conf/algo/): PPO, or parameter-space search (ARS).
ALGOS = ("ppo", "ars")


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


# ----------------------------------------------------------------------------- validation


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _positive_int(name: str, v: Any) -> None:
    require(_is_int(v) and v > 0, f"{name}={v!r} must be a positive integer")


def validate(cfg: dict[str, Any]) -> None:
    """Check a resolved training config; a one-line :class:`ConfigError` at the first problem."""
    seed = cfg["seed"]
    require(
        _is_int(seed) and seed >= 0,
        f"seed={seed!r} must be a non-negative integer (sweep: seed=0..9)",
    )
    t = cfg["train"]
    for key in (
        "epochs",
        "episodes_per_epoch",
        "checkpoint_every",
        "eval_every",
        "eval_episodes",
        "torch_threads",
    ):
        _positive_int(f"train.{key}", t[key])
    require(
        _is_int(t["eval_seed"]) and t["eval_seed"] >= 0,
        f"train.eval_seed={t['eval_seed']!r} must be a non-negative integer",
    )
    _positive_int("env.horizon", cfg["env"]["horizon"])
    require(
        _is_number(cfg["env"]["offset"]), f"env.offset={cfg['env']['offset']!r} must be a number"
    )
    kind = cfg["policy"]["kind"]
    require(
        kind in POLICY_KINDS,
        f"policy.kind={kind!r} is unknown (choose from: {', '.join(POLICY_KINDS)})",
    )
    flow, ctrl = cfg["flow"], cfg["controller"]
    require(
        _is_int(flow["layers"]) and flow["layers"] >= 0,
        f"flow.layers={flow['layers']!r} must be an integer >= 0 (0 = identity flow)",
    )
    _positive_int("flow.hidden", flow["hidden"])
    require(
        flow["init"] in ("identity", "xavier"),
        f"flow.init={flow['init']!r} is unknown (choose from: identity, xavier)",
    )
    require(
        _is_number(flow["scale_bound"]) and flow["scale_bound"] > 0,
        f"flow.scale_bound={flow['scale_bound']!r} must be a positive number",
    )
    require(
        isinstance(flow["axis_scale"], bool),
        f"flow.axis_scale={flow['axis_scale']!r} must be true/false",
    )
    require(
        _is_number(flow["length_scale"]) and flow["length_scale"] > 0,
        f"flow.length_scale={flow['length_scale']!r} must be a positive length [m]",
    )
    require(
        _is_number(ctrl["stiffness"]) and ctrl["stiffness"] > 0,
        f"controller.stiffness={ctrl['stiffness']!r} must be a positive number",
    )
    require(
        _is_number(ctrl["damping"]) and ctrl["damping"] > 0,
        f"controller.damping={ctrl['damping']!r} must be a positive number (D > 0)",
    )
    require(
        ctrl["damping_kind"] in ("constant", "flow"),
        f"controller.damping_kind={ctrl['damping_kind']!r} is unknown "
        "(choose from: constant, flow)",
    )
    sat = ctrl["saturation"]
    require(
        sat is None or (_is_number(sat) and sat > 0),
        f"controller.saturation={sat!r} must be null (none) or a positive force [N]",
    )
    if kind == "mlp":
        arch = cfg["policy"].get("net_arch")
        require(
            isinstance(arch, list) and all(_is_int(w) and w > 0 for w in arch),
            f"policy.net_arch={arch!r} must be a list of positive layer widths",
        )
        act = cfg["policy"].get("activation")
        require(
            act in ACTIVATION_NAMES,
            f"policy.activation={act!r} is unknown (choose from: {', '.join(ACTIVATION_NAMES)})",
        )
    name = cfg["algo"].get("name")
    require(name in ALGOS, f"algo.name={name!r} is unknown (choose from: {', '.join(ALGOS)})")
    learner(cfg).validate(cfg)


def learner(cfg: dict[str, Any]) -> Any:
    """The learner module of ``algo.name``: :mod:`cnfctl.learners.ppo` or
    :mod:`cnfctl.learners.ars`. Both provide ``validate``, ``n_envs``, ``wrap_env``,
    ``build_model``, ``load_model``, ``train_epoch``, ``evaluate_model`` and ``finalize``."""
    if cfg["algo"]["name"] == "ars":
        from cnfctl.learners import ars

        return ars
    from cnfctl.learners import ppo

    return ppo



def steps_per_epoch(cfg: dict[str, Any]) -> int:
    """Env steps of one epoch: ``train.episodes_per_epoch * env.horizon``."""
    return int(cfg["train"]["episodes_per_epoch"]) * int(cfg["env"]["horizon"])


def epoch_seed(seed: int, env_index: int, epoch: int) -> int:
    """Reset seed of env ``env_index`` at the start of ``epoch`` (base seed ``seed*1000 + i``)."""
    return int(np.random.SeedSequence([seed * 1000 + env_index, epoch]).generate_state(1)[0])


# ----------------------------------------------------------------------------- stop signals


class _Stop:
    """A stop request: SIGTERM / SIGINT in this process, or the launcher's shared ``event``.

    The run in progress checkpoints after its current update and ends KILLED — or, if
    ``requeue`` says why (a Slurm job at its time limit or requeued, :mod:`cnfctl.slurm`), goes
    back to SCHEDULED to be resumed by the requeued job (status REQUEUED).
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.sigints = 0
        self.installed = False
        self.event: Any = None  # a multiprocessing.Event set by a launcher's parent process
        self.requeue: str | None = None  # "time limit", "requeued by Slurm" (cnfctl.slurm)

    def reset(self) -> None:
        self.signum, self.sigints, self.requeue = None, 0, None

    def handler(self, signum: int, frame: Any) -> None:  # noqa: ARG002
        if signum == signal.SIGINT:
            self.sigints += 1
            if self.sigints >= 2:
                raise KeyboardInterrupt
        if self.signum is None:
            self.signum = signum
            then = (
                f"the job is requeued ({self.requeue}) and resumes the run"
                if self.requeue
                else "run KILLED"
            )
            print(
                f"\n{signal.Signals(signum).name}: stopping after the current update "
                f"(checkpoint, {then}); Ctrl-C again aborts",
                file=sys.stderr,
                flush=True,
            )

    def requested(self) -> bool:
        """True once a stop was requested (by a signal, or by the launcher's event)."""
        if self.signum is None and self.event is not None and self.event.is_set():
            self.signum = signal.SIGTERM
        return self.signum is not None


STOP = _Stop()


def install_stop_handlers(event: Any = None) -> None:
    """Install the stop handlers for the life of this process (the launchers' worker processes);
    ``event`` (a ``multiprocessing.Event``) lets the parent request a stop without a signal."""
    STOP.reset()
    STOP.event = event
    signal.signal(signal.SIGINT, STOP.handler)
    signal.signal(signal.SIGTERM, STOP.handler)
    STOP.installed = True


@contextlib.contextmanager
def graceful_stop() -> Iterator[_Stop]:
    """Within the block, SIGTERM and the first Ctrl-C set :data:`STOP` instead of killing us.

    Nested use is a no-op; outside the main thread (where handlers cannot be set) it does nothing.
    """
    if STOP.installed or threading.current_thread() is not threading.main_thread():
        yield STOP
        return
    STOP.reset()
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, STOP.handler)
    STOP.installed = True
    try:
        yield STOP
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        STOP.installed = False


# ----------------------------------------------------------------------------- env and model


def _horizon_terminal_wrapper() -> type:
    import gymnasium as gym

    class HorizonIsTerminal(gym.Wrapper):
        """The end of the fixed horizon is a real end: no value bootstrap."""

        def step(self, action: Any) -> Any:
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, reward, terminated or truncated, False, info

    return HorizonIsTerminal


def _import_pybullet_quietly() -> None:
    """Import pybullet with its C-level "pybullet build time" banner on stderr silenced."""
    if "pybullet" in sys.modules:
        return
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        sys.stderr.flush()
        os.dup2(null, 2)
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def make_env(cfg: dict[str, Any]) -> Any:
    """One dual-arm env with the run's ``env`` config (wrapped if ``algo.horizon_is_terminal``)."""
    _import_pybullet_quietly()
    from cnfctl.envs.dual_arm import DualArmPegInHoleEnv

    return learner(cfg).wrap_env(cfg, DualArmPegInHoleEnv(**cfg["env"]))


def _lean_dummy_vec_env() -> type:
    from stable_baselines3.common.vec_env import DummyVecEnv

    class LeanDummyVecEnv(DummyVecEnv):
        """SB3's DummyVecEnv without its per-step ``deepcopy`` of the infos (~40 us a step).

        The dual-arm env returns fresh info dicts every step, and PPO and our callback read them
        at once, so shallow copies are enough.
        """

        def step_wait(self) -> Any:
            for i, env in enumerate(self.envs):
                obs, self.buf_rews[i], terminated, truncated, info = env.step(self.actions[i])
                self.buf_dones[i] = terminated or truncated
                info["TimeLimit.truncated"] = truncated and not terminated
                if self.buf_dones[i]:
                    info["terminal_observation"] = obs
                    obs, self.reset_infos[i] = env.reset()
                self.buf_infos[i] = info
                self._save_obs(i, obs)
            return (
                self._obs_from_buf(),
                np.copy(self.buf_rews),
                np.copy(self.buf_dones),
                [dict(info) for info in self.buf_infos],
            )

    return LeanDummyVecEnv


def check_env(cfg: dict[str, Any]) -> None:
    """Build the run's environment once and reset it, so that mistakes only the environment can
    see (e.g. an unreachable ``env.offset``) are a one-line ConfigError before any run exists."""
    env = make_env(cfg)
    try:
        env.reset(seed=int(cfg["train"]["eval_seed"]))
    finally:
        env.close()


def make_vec_env(cfg: dict[str, Any]) -> Any:
    """The learner's environments (PPO: ``train.n_envs``), stepped in lockstep in this process."""
    n = learner(cfg).n_envs(cfg)
    return _lean_dummy_vec_env()([lambda: make_env(cfg) for _ in range(n)])


# ----------------------------------------------------------------------------- MLflow helpers


def _client() -> Any:
    import logging

    from mlflow.tracking import MlflowClient

    # mlflow resets its own loggers to INFO on import ("Creating initial MLflow database tables").
    for name in ("mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    return MlflowClient()


def set_tags(client: Any, run_id: str, tags: dict[str, str]) -> None:
    """Set several tags of a run in one batch (retrying on locks)."""
    from mlflow.entities import RunTag

    from cnfctl import tracking

    batch = [RunTag(k, str(v)) for k, v in tags.items()]
    tracking.retry(lambda: client.log_batch(run_id, tags=batch))


def log_rows(client: Any, run_id: str, rows: list[dict[str, Any]]) -> None:
    """Log epoch rows as MLflow metrics (step = ``env_steps``), in batches, retrying on locks."""
    from mlflow.entities import Metric

    from cnfctl import tracking

    now = int(time.time() * 1000)
    metrics = [
        Metric(key=k, value=float(v), timestamp=now, step=int(row["env_steps"]))
        for row in rows
        for k, v in row.items()
        if k != "env_steps" and v is not None and not (isinstance(v, float) and math.isnan(v))
    ]
    for i in range(0, len(metrics), 900):
        batch = metrics[i : i + 900]
        tracking.retry(lambda b=batch: client.log_batch(run_id, metrics=b))


def logged_steps(client: Any, run_id: str) -> set[int]:
    """Env-step counts of the epochs already logged to MLflow for ``run_id``."""
    from cnfctl import tracking

    history = tracking.retry(lambda: client.get_metric_history(run_id, "epoch"))
    return {int(m.step) for m in history}


def _log_artifact(client: Any, run_id: str, path: Path, artifact_path: str | None = None) -> None:
    from cnfctl import tracking

    if path.is_dir():
        tracking.retry(lambda: client.log_artifacts(run_id, str(path), artifact_path))
    elif path.exists():
        tracking.retry(lambda: client.log_artifact(run_id, str(path), artifact_path))


def _terminate(client: Any, run_id: str, status: str) -> None:
    from cnfctl import tracking

    tracking.retry(lambda: client.set_terminated(run_id, status=status))


def mark_not_started(
    run_id: str, status: str = "KILLED", message: str = "stopped before it started"
) -> None:
    """End a (SCHEDULED) run that never ran; used by the launchers when a sweep stops early."""
    from cnfctl import tracking

    client = _client()
    tracking.retry(lambda: client.set_tag(run_id, "cnfctl.note", message))
    _terminate(client, run_id, status)


# ----------------------------------------------------------------------------- the job


def train_one(
    cfg: dict[str, Any],
    run_id: str,
    position: int | None = None,
    on_epoch: Callable[[dict[str, Any]], bool] | None = None,
) -> RunResult:
    """Train one configuration into the existing MLflow run ``run_id``; return how it ended.

    ``position`` is the row of this run's progress bar (parallel launchers give one per worker).
    If the run folder holds a checkpoint, training continues from the last one.
    ``on_epoch`` (optional) is called with a copy of each epoch's metrics row; if it returns True
    the run stops there (checkpoint, status KILLED), e.g. an Optuna trial being pruned.
    """
    import torch

    from cnfctl import tracking

    validate(cfg)
    folder = runs.run_dir(cfg, run_id)
    result = RunResult(
        run_id=run_id,
        policy=str(cfg["policy"]["name"]),
        seed=int(cfg["seed"]),
        status="FAILED",
        run_dir=str(folder),
    )
    tracking.configure(cfg["tracking"]["uri"], cfg["tracking"].get("artifact_root"))
    client = _client()
    if STOP.requested() and STOP.requeue:  # requeued before it started: nothing to save
        result.status, result.message = "REQUEUED", f"{STOP.requeue} before it started"
        _mark_requeued(client, run_id, result.message)
        return result
    if STOP.requested():  # a sweep that is stopping handed us a job: do not start it
        mark_not_started(run_id)
        result.status, result.message = "KILLED", "stopped before it started"
        return result
    torch.set_num_threads(int(cfg["train"]["torch_threads"]))
    torch.distributions.Distribution.set_default_validate_args(False)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / "config.yaml").exists():
        from omegaconf import OmegaConf

        (folder / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(cfg)))
    tracking.retry(lambda: client.update_run(run_id, status="RUNNING"))
    set_tags(
        client,
        run_id,
        {
            "cnfctl.host": socket.gethostname(),
            "cnfctl.pid": str(os.getpid()),
            "cnfctl.run_dir": str(folder.resolve()),
        },
    )
    try:
        with graceful_stop():
            _train(cfg, run_id, folder, client, result, position, on_epoch)
    except KeyboardInterrupt:
        result.status, result.message = "KILLED", "aborted (second Ctrl-C), no final checkpoint"
        with contextlib.suppress(Exception):
            _terminate(client, run_id, "KILLED")
        raise
    except Exception as exc:  # noqa: BLE001 - any failure ends the run FAILED, the sweep goes on
        text = traceback.format_exc()
        (folder / "error.txt").write_text(text)
        result.status = "FAILED"
        result.message = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        with contextlib.suppress(Exception):
            tracking.retry(lambda: client.set_tag(run_id, "cnfctl.error", result.message[:4000]))
            _log_artifact(client, run_id, folder / "error.txt")
            _log_artifact(client, run_id, folder / "metrics.csv")
        with contextlib.suppress(Exception):
            _terminate(client, run_id, "FAILED")
        return result
    if result.status == "REQUEUED":  # the requeued job resumes this run: not ended
        _mark_requeued(client, run_id, result.message)
        return result
    _terminate(client, run_id, result.status)
    return result


def _mark_requeued(client: Any, run_id: str, message: str) -> None:
    """A run whose Slurm job was requeued goes back to SCHEDULED (tags ``cnfctl.requeues``,
    ``cnfctl.note``); the requeued job resumes it."""
    from cnfctl import tracking

    tags = tracking.retry(lambda: client.get_run(run_id)).data.tags
    n = int(tags.get("cnfctl.requeues", "0")) + 1
    set_tags(client, run_id, {"cnfctl.requeues": str(n), "cnfctl.note": message})
    tracking.retry(lambda: client.update_run(run_id, status="SCHEDULED"))


def _train(
    cfg: dict[str, Any],
    run_id: str,
    folder: Path,
    client: Any,
    result: RunResult,
    position: int | None,
    on_epoch: Callable[[dict[str, Any]], bool] | None = None,
) -> None:
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    epochs, seed = int(cfg["train"]["epochs"]), int(cfg["seed"])
    t = cfg["train"]
    vec_env = make_vec_env(cfg)
    try:
        algo = learner(cfg)
        ckpt = runs.last_checkpoint(folder / "checkpoints")
        if ckpt is None:
            model = algo.build_model(cfg, vec_env)
            rows: list[dict[str, Any]] = []
            epoch, wall_before = 0, 0.0
            _log_artifact(client, run_id, folder / "config.yaml")
            _log_artifact(client, run_id, folder / "command.txt")
        else:
            state, rng, rows = runs.load_checkpoint(ckpt)
            model = algo.load_model(ckpt / "model.zip", vec_env, cfg)
            runs.set_rng_state(rng)
            epoch, wall_before = int(state["epoch"]), float(state["wall_clock_s"])
            model.num_timesteps = int(state["env_steps"])
            # Epochs up to the checkpoint that did not reach MLflow yet (killed before the flush).
            done = logged_steps(client, run_id)
            log_rows(client, run_id, [r for r in rows if int(r["env_steps"]) not in done])
        result.epochs, result.env_steps = epoch, int(model.num_timesteps)
        flushed = len(rows)
        rng_at_epoch = runs.rng_state()
        last_saved = epoch
        bar = tqdm(
            total=epochs,
            initial=epoch,
            position=position,
            leave=position in (None, 0),
            desc=f"{cfg['policy']['name']} s{seed}",
            unit="ep",
            file=sys.stderr,
            disable=not t["progress"],
            dynamic_ncols=True,
            mininterval=0.5,
        )

        def checkpoint(at: int) -> None:
            nonlocal flushed, last_saved
            wall = wall_before + time.perf_counter() - t_start
            path = runs.save_checkpoint(
                folder / "checkpoints",
                at,
                model,
                {"env_steps": int(model.num_timesteps), "wall_clock_s": wall, "run_id": run_id},
                rng_at_epoch,
                rows,
            )
            _log_artifact(client, run_id, path, f"checkpoints/{path.name}")
            log_rows(client, run_id, rows[flushed:])
            runs.write_metrics_csv(folder / "metrics.csv", rows)
            flushed, last_saved = len(rows), at

        while epoch < epochs and not STOP.requested():
            row = algo.train_epoch(model, vec_env, cfg, epoch + 1)
            if row is None:  # rollout stopped by a signal
                break
            epoch += 1
            rng_at_epoch = runs.rng_state()
            if epoch % t["eval_every"] == 0 or epoch == epochs:
                row.update(algo.evaluate_model(model, vec_env, cfg))
            row["wall_clock_s"] = wall_before + time.perf_counter() - t_start
            rows.append(row)
            result.epochs, result.env_steps = epoch, int(model.num_timesteps)
            bar.update(1)
            bar.set_postfix(
                succ=f"{row['success_rate']:.2f}", ret=f"{row['return_mean']:.1f}", refresh=False
            )
            if epoch % t["checkpoint_every"] == 0 or epoch == epochs:
                checkpoint(epoch)
            if on_epoch is not None and on_epoch(dict(row)):
                break  # stopped by the caller (e.g. a pruned trial): ends KILLED below
        bar.close()
        if epoch > last_saved:  # stopped between checkpoints: keep what was done
            checkpoint(epoch)
        wall = wall_before + time.perf_counter() - t_start
        evals = [r for r in rows if "eval_success_rate" in r]
        result.wall_clock_s = wall
        if evals:
            result.eval_success_rate = evals[-1]["eval_success_rate"]
            result.eval_return = evals[-1]["eval_return"]
        if epoch < epochs and STOP.requeue and STOP.signum:
            result.status = "REQUEUED"
            result.message = f"{STOP.requeue} at epoch {epoch}: checkpointed, the job resumes it"
            _log_artifact(client, run_id, folder / "metrics.csv")
            return
        if epoch < epochs:
            result.status = "KILLED"
            result.message = (
                f"stopped by {signal.Signals(STOP.signum).name} at epoch {epoch}"
                if STOP.signum
                else f"stopped at epoch {epoch}"
            )
            _log_artifact(client, run_id, folder / "metrics.csv")
            return
        algo.finalize(model)
        model.save(folder / "model.zip")
        train_s = sum(r["rollout_s"] + r["update_s"] for r in rows)
        final = {
            "run_id": run_id,
            "policy": cfg["policy"]["name"],
            "algo": cfg["algo"]["name"],
            "seed": seed,
            "epochs": epoch,
            "env_steps": int(model.num_timesteps),
            "wall_clock_s": wall,
            "env_steps_per_s": model.num_timesteps / train_s if train_s > 0 else None,
            "eval_success_rate": result.eval_success_rate,
            "eval_return": result.eval_return,
        }
        runs.write_json(folder / "final.json", final)
        for name in ("metrics.csv", "final.json", "model.zip", "command.txt"):
            _log_artifact(client, run_id, folder / name)
        from cnfctl import tracking

        tracking.retry(
            lambda: client.log_metric(
                run_id, "wall_clock_total_s", wall, step=int(model.num_timesteps)
            )
        )
        result.status = "FINISHED"
    finally:
        vec_env.close()

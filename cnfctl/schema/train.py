"""The training config (``cnfctl train``; docs/learning.md): the schema of ``conf/train.yaml``
and of its groups ``train``, ``tracking`` and ``launcher``, and :class:`TrainConfig`, the whole
config, checked as one (:meth:`TrainConfig.check`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from cnfctl.errors import is_int, require
from cnfctl.schema.env import EnvSettings
from cnfctl.schema.fields import (
    Settings,
    at_least,
    boolean,
    check_fields,
    choice,
    integer_in,
    optional,
    positive,
    positive_int,
    setting,
)
from cnfctl.schema.policy import ControllerSettings, FlowSettings, PolicySettings

__all__ = [
    "LAUNCHERS",
    "MAX_EPOCH_STEPS",
    "MAX_SEED",
    "LauncherSettings",
    "LoopSettings",
    "TrackingSettings",
    "TrainConfig",
]

#: Largest seed numpy's and torch's global seeding take (2**32 - 1).
MAX_SEED = 2**32 - 1
#: Most env steps one epoch may collect (PPO's rollout buffer holds them all).
MAX_EPOCH_STEPS = 10_000_000
#: ``launcher.name`` values (conf/launcher/).
LAUNCHERS = ("serial", "local", "slurm")


def _workers(v: Any) -> str | None:
    ok = v == "auto" or (is_int(v) and v > 0)
    return None if ok else "must be a positive integer or auto (processes that step the run's envs)"


@dataclass(eq=False)
class LoopSettings(Settings):
    """The training loop (``train.*``): budget, checkpoints, evaluation, held-out, output."""

    epochs: int = setting("training epochs", "epochs", positive_int)
    episodes_per_epoch: int = setting("episodes per epoch", "episodes", positive_int)
    n_envs: int = setting("environments stepped in lockstep (PPO)", "", None)
    checkpoint_every: int = setting("epochs between checkpoints", "epochs", positive_int)
    eval_every: int = setting("epochs between deterministic evaluations", "epochs", positive_int)
    eval_episodes: int = setting("episodes per evaluation", "episodes", positive_int)
    eval_seed: int = setting(
        "seed of the evaluation starts", "", at_least(0, "a non-negative integer")
    )
    heldout_episodes: int = setting(
        "held-out starts per run", "episodes", at_least(1, "an integer (held-out starts per run)")
    )
    heldout_seed: int = setting("seed of the held-out starts", "", at_least(0))
    torch_threads: int = setting("torch threads per job", "", positive_int)
    workers: Any = setting("processes that step the run's envs (or auto)", "", _workers)
    progress: bool = setting("a progress bar per run", "", boolean)
    gif: bool = setting("a rollout GIF at the end", "", boolean)
    gif_frames: int = setting("frames of that GIF", "", positive_int)
    out: str = setting("run folders go to <out>/<experiment>/<run_id>/")


@dataclass(eq=False)
class TrackingSettings(Settings):
    """Where runs are tracked (MLflow)."""

    uri: str = setting("the MLflow tracking URI")
    artifact_root: str | None = setting("where artifacts go (null: beside the store)")
    timeout: float | None = setting(
        "how long to wait for a tracking server", "s", optional(positive, "none")
    )


@dataclass(eq=False)
class LauncherSettings(Settings):
    """Where the runs of a sweep run: one after another, in local processes, or on Slurm."""

    name: str = setting("serial | local | slurm", "", choice(*LAUNCHERS))
    jobs: int = setting("runs at once", "", positive_int)
    max_runs: int = setting("the largest sweep taken", "runs", positive_int)
    start_method: str | None = setting(
        "how local processes start",
        "",
        optional(choice("spawn", "forkserver"), "serial"),
        absent=None,
    )
    cluster: str | None = setting("slurm, or submitit's local executor", "", absent=None)
    partition: str | None = setting("Slurm partition (null: the cluster's)", absent=None)
    time: float | None = setting("minutes per job", "min", optional(positive, "-"), absent=None)
    cpus: int | None = setting("cpus per task", "", optional(positive, "-"), absent=None)
    workers: Any = setting("train.workers of a task", "", absent=None)
    mem_gb: float | None = setting("memory per task", "GB", optional(positive, "-"), absent=None)
    folder: str | None = setting("submitit's pickles and logs", absent=None)
    signal_delay_s: float | None = setting(
        "USR2 this long before the time limit", "s", optional(positive, "-"), absent=None
    )
    max_timeouts: int | None = setting("time limits a run may reach", "", absent=None)

    def check(self) -> None:
        """The keys of the chosen launcher."""
        if self.name == "local":
            require(
                self.start_method in ("spawn", "forkserver"),
                f"launcher.start_method={self.start_method!r} is not allowed (choose from: "
                "spawn, forkserver)",
            )
        if self.name == "slurm":
            wrong = choice("slurm", "local")(self.cluster)
            require(not wrong, f"launcher.cluster={self.cluster!r} {wrong}")
            for key in ("time", "cpus", "mem_gb", "signal_delay_s"):
                v = getattr(self, key)
                require(positive(v) is None, f"launcher.{key}={v!r} must be a positive number")
            wrong = at_least(0)(self.max_timeouts)
            require(not wrong, f"launcher.max_timeouts={self.max_timeouts!r} {wrong}")


def _seed(v: Any) -> str | None:
    wrong = integer_in(0, MAX_SEED)(v)
    return f"{wrong} (numpy's and torch's seed range; sweep: seed=0..9)" if wrong else None


def _experiment(v: Any) -> str | None:
    if isinstance(v, str) and v.strip():
        return None
    return (
        "must be a name (the MLflow experiment; run folders go to <train.out>/<experiment>/), "
        "e.g. experiment=train"
    )


@dataclass(eq=False)
class TrainConfig(Settings):
    """One training run's config: ``conf/train.yaml`` with its groups and the overrides."""

    seed: int = setting("seed of PPO, torch, numpy and the envs", "", _seed)
    experiment: str = setting("the MLflow experiment", "", _experiment)
    flow: FlowSettings = field(default_factory=FlowSettings)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    policy: PolicySettings = field(default_factory=PolicySettings)
    env: EnvSettings = field(default_factory=EnvSettings)
    train: LoopSettings = field(default_factory=LoopSettings)
    #: the learner's settings: PPOSettings, ARSSettings or CMASettings (conf/algo/NAME.yaml)
    algo: Any = None
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    launcher: LauncherSettings = field(default_factory=LauncherSettings)
    #: the option chosen in each config group (``group.policy: cnf_ti``), set by composition
    group: dict[str, str | None] | None = None
    #: the preset `cnfctl train` composes per policy (read before composition, then dropped)
    presets: dict[str, str] | None = None

    def check(self) -> None:
        """Every field, then what one group asks of another (a one-line ConfigError at the
        first problem): the epoch fits the rollout buffer, the flow's gains their bound, the
        policy its net, the learner its policy and epoch, the launcher its keys."""
        check_fields(self)
        steps = self.train.episodes_per_epoch * self.env.horizon
        require(
            steps <= MAX_EPOCH_STEPS,
            f"train.episodes_per_epoch={self.train.episodes_per_epoch} x env.horizon="
            f"{self.env.horizon} = {steps:,} env steps per epoch; at most {MAX_EPOCH_STEPS:,} "
            "(the rollout buffer must fit in memory)",
        )
        self.flow.check_with(self.controller.stiffness)
        self.controller.check()
        self.policy.check()
        self.algo.check_with(self)
        self.launcher.check()

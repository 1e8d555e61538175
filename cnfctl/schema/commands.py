"""The other commands' configs: one schema per primary config of conf/ besides ``train``
(``conf/NAME.yaml`` names ``NAME_schema`` first in its defaults list), every field with its help
text, unit and check. Their checks are the commands' own, done as composition hands the config
over (:func:`cnfctl.schema.command_config`); what needs more than the config (a run folder, the
reference controllers of conf/references.yaml, the math core's lists) stays with the command.

>>> from cnfctl.config import compose
>>> from cnfctl.schema import command_config
>>> command_config(compose("play", ["episodes=3"])).episodes
3
>>> command_config(compose("play", ["episodes=0"]))
Traceback (most recent call last):
    ...
cnfctl.errors.ConfigError: episodes=0 must be an integer >= 1
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from cnfctl.errors import is_int, is_number, require
from cnfctl.schema.env import EnvSettings
from cnfctl.schema.fields import (
    Settings,
    at_least,
    boolean,
    check_fields,
    choice,
    non_negative,
    number,
    positive,
    positive_int,
    setting,
)
from cnfctl.schema.train import LauncherSettings, LoopSettings, TrackingSettings, TrainConfig

__all__ = [
    "DEMO_CONTROLLERS",
    "MAX_AGENTS",
    "MAX_TRAJECTORY",
    "START_RULES",
    "DualArmDemoConfig",
    "EvalHeldoutConfig",
    "EvalOffsetsConfig",
    "LeversConfig",
    "PlayConfig",
    "PointmassConfig",
    "ReferencesConfig",
    "ReportConfig",
    "StudyConfig",
    "TuneConfig",
    "TuneSettings",
    "UIConfig",
    "VerifyConfig",
]

#: Most agents ``cnfctl demo pointmass`` takes (the Laplacian is a dense n x n matrix).
MAX_AGENTS = 1000
#: Most values (steps + 1) x instances x n x d of one point-mass trajectory (positions,
#: velocities and V are kept for the figures: about 1 GB in float64 at this size).
MAX_TRAJECTORY = 50_000_000
#: ``demo_controller`` values of ``cnfctl demo dualarm``.
DEMO_CONTROLLERS = ("scripted", "linear")
#: ``start_rule`` values of Table I: both start targets displaced (the paper's), or the socket's
#: lowered by what the peg arm could not reach (docs/experiments.md, "Table I").
START_RULES = ("paper", "relative")

_seed = at_least(0)
_count = at_least(1)
_name = "the choice of each config group, set by composition"


def _need(ok: Any, what: str) -> Any:
    """A check in the point-mass demo's words: ``is not allowed: need <what>``."""
    return lambda v: None if ok(v) else f"is not allowed: need {what}"


_agents = _need(lambda v: is_int(v) and 2 <= v <= MAX_AGENTS, f"2 <= n <= {MAX_AGENTS} agents")
_pm_count = _need(lambda v: is_int(v) and v >= 1, "a positive integer")
_pm_positive = _need(lambda v: is_number(v) and v > 0, "a finite positive value")


def _overrides(v: Any) -> str | None:
    ok = isinstance(v, Sequence) and not isinstance(v, str)
    ok = ok and all(isinstance(o, str) and "=" in o for o in v)
    return None if ok else "must be a list of KEY=VALUE overrides"


def _name_check(v: Any) -> str | None:
    return None if isinstance(v, str) and v.strip() else "must be a name"


def _numbers(v: Any) -> str | None:
    ok = isinstance(v, Sequence) and not isinstance(v, str) and all(map(is_number, v))
    return None if ok else "must be a list of numbers"


@dataclass(eq=False)
class Command(Settings):
    """What every command's config has: the group choices composition records."""

    group: dict[str, str | None] | None = field(default=None, metadata={"help": _name})

    def check(self) -> None:
        """Every field (a command whose fields ask of one another adds its own checks)."""
        check_fields(self)


@dataclass(eq=False)
class PointmassConfig(Command):
    """``cnfctl demo pointmass`` (conf/pointmass.yaml; docs/method.md)."""

    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    n: int = setting("Number of agents (>= 2).", "", _agents)
    d: int = setting(
        "Dimension of each agent's position.", "", _need(lambda v: is_int(v) and v >= 1, "d >= 1")
    )
    controller: str = setting("cnf_n | cnf_ti.")
    graph: str = setting("complete | path | ring | star | custom.")
    adjacency: Any = setting("The custom graph: a 0/1 symmetric n x n list of lists.")
    normalize: bool = setting("Use L / n instead of L.", "", boolean)
    layers: int = setting(
        "Flow depth (0 = identity flow).",
        "",
        _need(lambda v: is_int(v) and v >= 0, "an integer >= 0 (0 = identity flow)"),
    )
    hidden: int = setting("Width of the coupling MLPs.", "", _pm_positive)
    init: str = setting("Flow weights: xavier | identity.", "", choice("xavier", "identity"))
    flow_gain: float = setting("xavier: the last layers' weights scaled by this.", "", _pm_positive)
    stiffness: float = setting("Consensus gain k.", "", _pm_positive)
    damping: float = setting("Damping c.", "", _pm_positive)
    damping_kind: str = setting("constant | flow (J^T D J).")
    mass: float = setting("Mass of every agent.", "kg", _pm_positive)
    instances: int = setting("Random initial states to simulate.", "", _pm_count)
    steps: int = setting("Integration steps.", "", _pm_count)
    dt: float = setting("Fixed integration step.", "s", _pm_positive)
    integrator: str = setting("rk4 | euler (semi-implicit).")
    init_pos_scale: float = setting("Initial positions ~ U(-scale, scale)^d.", "", non_negative)
    init_vel_scale: float = setting("Initial velocities ~ U(-scale, scale)^d.", "", non_negative)
    seed: int = setting("Seed of the flow weights and initial states.", "", _seed)
    translate: bool = setting("Also run every instance translated (Fig. 5b).", "", boolean)
    translation: list[float] = setting("The translation of --translate.", "", _numbers)
    out: str | None = setting("Output folder (null: a new folder under runs/demo/).")
    experiment: str = setting("The MLflow experiment.", "", _name_check)

    def check(self) -> None:
        """Every field, the trajectory's size, the translation's length."""
        check_fields(self)
        size = (self.steps + 1) * self.instances * self.n * self.d
        require(
            size <= MAX_TRAJECTORY,
            f"steps={self.steps}, instances={self.instances}, n={self.n}, d={self.d} give "
            f"{size:,} values per trajectory; at most {MAX_TRAJECTORY:,} fit in memory (fewer "
            "steps or instances)",
        )
        if self.translate:
            require(
                len(self.translation) == self.d,
                f"translation={list(self.translation)} must have d={self.d} entries",
            )


@dataclass(eq=False)
class DualArmDemoConfig(Command):
    """``cnfctl demo dualarm`` (conf/dualarm.yaml; docs/environment.md)."""

    env: EnvSettings = field(default_factory=EnvSettings)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    demo_controller: str = setting(
        "scripted (two-phase inserter) | linear (linear consensus).",
        "",
        choice(*DEMO_CONTROLLERS),
    )
    seed: int = setting("Seed of the first episode.", "", _seed)
    episodes: int = setting("Rollouts; the GIF shows the first.", "", _count)
    out: str | None = setting("Output folder (null: runs/demo/dualarm-<timestamp>/).")
    gif_every: int = setting("GIF frame stride.", "env steps", _count)
    gif_fps: float = setting("GIF playback rate.", "frames/s", positive)
    mlflow: bool = setting("Also log to MLflow (tracking.uri).", "", boolean)
    experiment: str = setting("The MLflow experiment.", "", _name_check)
    linear: dict[str, float] = setting("LinearConsensus: k [N/m], c [N s/m].")
    scripted: dict[str, float] = setting("ScriptedInserter's gains and set-points.")


@dataclass(eq=False)
class PlayConfig(Command):
    """``cnfctl play`` (conf/play.yaml): roll a trained run out, as a GIF."""

    env: EnvSettings = field(default_factory=EnvSettings)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    run: str | None = setting("A run folder (with model.zip) or a run id below runs_dir.")
    runs_dir: str = setting("Where run ids are looked up (recursively).")
    offset: float = setting("Vertical offset of both start targets.", "m", number)
    episodes: int = setting("Rollouts; the GIF shows the first.", "", _count)
    seed: int = setting("Seed of the first episode.", "", _seed)
    out: str | None = setting("Output folder (null: runs/play/<run id>/<timestamp>/).")
    gif_every: int = setting("GIF frame stride.", "env steps", _count)
    gif_fps: float = setting("GIF playback rate.", "frames/s", positive)
    trust: bool = setting("Also load a model.zip only unpickling can.", "", boolean)
    torch_threads: int = setting("torch threads of the policy.", "", _count)


def _reference_names(v: Any) -> str | None:
    ok = (
        v is None
        or isinstance(v, str)
        or (isinstance(v, Sequence) and all(isinstance(n, str) for n in v))
    )
    return None if ok else "must be null, a reference's name or a list of names"


@dataclass(eq=False)
class EvalOffsetsConfig(Command):
    """``cnfctl eval-offsets`` (conf/eval_offsets.yaml): Table I (docs/experiments.md)."""

    env: EnvSettings = field(default_factory=EnvSettings)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    launcher: LauncherSettings = field(default_factory=LauncherSettings)
    runs: Any = setting("null: the best finished run per policy; or run ids (a list, ID,ID).")
    runs_dir: str = setting("The folder searched for finished run folders.")
    offsets: list[float] = setting("|z displacement| of both start targets.", "m")
    directions: list[int] = setting("Signs of the displacement: +1 up, -1 down.")
    trials: int = setting(
        "Episodes per cell.",
        "",
        lambda v: None if is_int(v) and v >= 1 else "must be an integer >= 1 (episodes per cell)",
    )
    seed: int = setting("Seed of the first episode of every cell.", "", _seed)
    out: str | None = setting("Output folder (null: runs/eval_offsets/<timestamp>/).")
    experiment: str = setting("The MLflow experiment of the evaluation.", "", _name_check)
    trust: bool = setting("Also load a model.zip only unpickling can.", "", boolean)
    torch_threads: int = setting("torch threads of the policy.", "", _count)
    pool: bool = setting("Pool every run of a policy (not its best run).", "", boolean)
    controller: Any = setting("Reference controllers (conf/references.yaml).", "", _reference_names)
    learned: bool = setting("false: only the reference controllers.", "", boolean)
    start_rule: str = setting("paper | relative.", "", choice(*START_RULES))
    reuse: bool = setting("Reuse the cells a table already holds.", "", boolean)

    def check(self) -> None:
        """Every field, the offsets and directions, the launcher's keys."""
        check_fields(self)
        offsets = self.offsets
        require(
            len(offsets) > 0 and all(is_number(o) for o in offsets),
            f"offsets={offsets!r} must be a non-empty list of numbers [m], e.g. offsets=[0.05,0.1]",
        )
        require(
            all(o >= 0 for o in offsets),
            f"offsets={list(offsets)} must be >= 0 (the sign is given by directions)",
        )
        dirs = self.directions
        require(
            len(dirs) > 0 and all(d in (1, -1) for d in dirs),
            f"directions={dirs!r} must be a non-empty list of +1 and/or -1",
        )
        self.launcher.check()


@dataclass(eq=False)
class EvalHeldoutConfig(Command):
    """``cnfctl eval-heldout`` (conf/eval_heldout.yaml): the held-out starts of finished runs."""

    env: EnvSettings = field(default_factory=EnvSettings)
    train: LoopSettings = field(default_factory=LoopSettings)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    launcher: LauncherSettings = field(default_factory=LauncherSettings)
    runs_dir: str = setting("The folder searched for finished run folders.")
    learned: bool = setting("false: no runs, only the reference controllers.", "", boolean)
    redo: bool = setting("Evaluate runs that have held-out keys again.", "", boolean)
    controller: Any = setting("Reference controllers (conf/references.yaml).", "", _reference_names)
    out: str | None = setting("Output folder (null: runs/eval_heldout/<timestamp>/).")
    experiment: str = setting("The MLflow experiment of the evaluation.", "", _name_check)
    trust: bool = setting("Also load a model.zip only unpickling can.", "", boolean)
    torch_threads: int = setting("torch threads of the policy.", "", _count)

    def check(self) -> None:
        super().check()
        self.launcher.check()


@dataclass(eq=False)
class ReportConfig(Command):
    """``cnfctl report`` (conf/report.yaml): the tracked runs as a table and figures."""

    tracking: TrackingSettings = field(default_factory=TrackingSettings)


def _port(v: Any) -> str | None:
    return None if is_int(v) and 0 < v < 65536 else "must be a port number in 1..65535"


@dataclass(eq=False)
class UIConfig(Command):
    """``cnfctl ui`` (conf/ui.yaml): the MLflow UI on the tracking store."""

    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    port: int = setting("The UI's port on 127.0.0.1.", "", _port)


@dataclass(eq=False)
class ReferencesConfig(Settings):
    """The reference controllers of Table I (conf/references.yaml): each a ``kind`` and gains."""

    scripted: dict[str, Any] = setting("The scripted inserter's gains and set-points.")
    linear_best: dict[str, Any] = setting("The best linear consensus controller's gains.")

    def check(self) -> None:
        check_fields(self)


@dataclass(eq=False)
class VerifyConfig(Command):
    """``cnfctl verify`` (conf/verify.yaml): retrain runs and compare (docs/experiments.md)."""

    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    epochs: int = setting("Epochs retrained (at most the run's).", "epochs", positive_int)
    runs_dir: str = setting("Where a run given by its id is looked up.")
    results: str = setting("--study: the committed results tree.")
    progress: bool = setting("The retrain's progress bar.", "", boolean)
    trust: bool = setting("Also load a model.zip only unpickling can.", "", boolean)
    scratch: str | None = setting("Where the scratch folder is created (null: the system's).")
    tolerance: dict[str, float] = setting("Metrics' tolerances (relative).")
    strict: bool = setting("Fail on any difference outside the tolerances.", "", boolean)
    eval_rtol: float = setting("Relative tolerance of the evaluations.", "", non_negative)
    code: list[str] = setting("The files whose commits decide a verdict.")

    def check(self) -> None:
        """Every field, each tolerance."""
        check_fields(self)
        bad = [k for k, v in (self.tolerance or {}).items() if not is_number(v) or v < 0]
        require(not bad, f"tolerance.{bad[0] if bad else ''} must be a number >= 0 (relative)")


@dataclass(eq=False)
class PrunerSettings(Settings):
    """Optuna's median pruner."""

    startup_trials: int = setting("no pruning until this many trials are done", "", at_least(0))
    warmup_epochs: int = setting("no pruning in a trial's first epochs", "epochs", at_least(0))


@dataclass(eq=False)
class TuneSettings(Settings):
    """``tune.*``: the Optuna study of ``cnfctl tune`` (docs/experiments.md)."""

    trials: int = setting("COMPLETE + PRUNED trials of the study", "", _count)
    budget: int = setting("env steps per trial", "steps", _count)
    space: str | None = setting("the search space: conf/tune/<space>.yaml or a YAML path")
    study: str | None = setting("the Optuna study's name (null: the space's)")
    out: str = setting("<out>/<study>/: summary.md, importance.png, tuned.yaml")
    storage: str = setting("the Optuna SQLite file")
    write_to: str | None = setting("where the best settings go (null: conf/tuned/<study>.yaml)")
    seed: int = setting("TPE sampler seed", "", _seed)
    startup_trials: int = setting("TPE: random trials first", "", at_least(0))
    objective_epochs: int = setting("last epochs the objective averages", "epochs", _count)
    return_weight: float = setting("weight of the return in the objective", "", non_negative)
    pruner: PrunerSettings = field(default_factory=PrunerSettings)
    top: int = setting("trials listed in the summary", "", _count)

    def check(self) -> None:
        check_fields(self, "tune.")
        require(self.study is None or str(self.study).strip() != "", "tune.study must not be empty")


@dataclass(eq=False)
class TuneConfig(TrainConfig):
    """``cnfctl tune`` (conf/tune.yaml): a training config, each trial's, and ``tune.*``."""

    tune: TuneSettings = field(default_factory=TuneSettings)

    def check(self) -> None:
        self.tune.check()
        super().check()


def _groups(v: Any) -> str | None:
    ok = v is None or (isinstance(v, Sequence) and all(isinstance(g, Sequence) for g in v))
    return None if ok else "must be a list of lists of entry names"


@dataclass(eq=False)
class StudyConfig(Command):
    """``cnfctl study`` (conf/study.yaml, the main plan; conf/levers.yaml, ``plan=levers``)."""

    launcher: LauncherSettings = field(default_factory=LauncherSettings)
    experiment: str = setting("The MLflow experiment of the study's runs.", "", _name_check)
    results: str = setting("The committed results tree.")
    seeds: Any = setting("Seeds of every entry without its own (a..b, or a list).")
    only: Any = setting("null: every entry; or the names to train in this sitting.")
    extra: list[str] = setting("Overrides of every training run.", "", _overrides)
    offsets: list[str] = setting("Overrides of Table I (cnfctl eval-offsets).", "", _overrides)
    references: Any = setting("The reference controllers of the tables.", "", _reference_names)
    targets: dict[str, Any] = setting("What the plan's entries should reach (the page's).")
    record: str = setting("<results>/<record>: the plan and its sittings.")
    page: str = setting("<results>/<page>: the generated page.")
    curves: str = setting("<results>/<curves>: its learning-curve figure.")
    entries: dict[str, Any] = setting("The plan: name -> {preset, policy, seeds, overrides}.")
    groups: Any = setting("The page's groups of entries.", "", absent=None)
    ablations: Any = setting("Pairs of entries compared.", "", _groups, absent=None)
    #: the plan's name (``plan=NAME`` of the command line; set by cnfctl study)
    plan: str = field(default="main", metadata={"help": "the plan (main, levers)"})

    def check(self) -> None:
        """Every field, the launcher's keys."""
        check_fields(self)
        self.launcher.check()


@dataclass(eq=False)
class LeversConfig(StudyConfig):
    """``cnfctl study plan=levers`` (conf/levers.yaml): the levers' plan."""

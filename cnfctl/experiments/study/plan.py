"""A plan of the study (docs/experiments.md, "The study"): its entries (a preset of
conf/experiment/, a policy, seeds) from ``conf/study.yaml`` (the main plan) or ``conf/levers.yaml``
(``plan=levers``), the config of each run, and what a sitting does with each (done, export,
resume, reuse or new; :mod:`cnfctl.experiments.study.study`, step 1).
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl import config_diff, runs
from cnfctl.config import CONF_DIR, PRESET_GROUP, compose, expand_sweep, group_options
from cnfctl.errors import require, require_choice
from cnfctl.experiments.evaluation.references import controller_names
from cnfctl.experiments.launch import sweep as launch
from cnfctl.experiments.launch.launchers import validate_launcher
from cnfctl.runs import RunFolder, read_yaml
from cnfctl.schema import TrainConfig, as_dict, command_config, parse
from cnfctl.schema.commands import StudyConfig

#: Top-level keys of conf/study.yaml (overrides of these configure the study itself).
STUDY_KEYS = (
    "launcher",
    "experiment",
    "results",
    "seeds",
    "only",
    "extra",
    "entries",
    "record",
    "page",
    "curves",
    "offsets",
    "references",
    "targets",
    "ablations",
    "groups",
)
#: At most this many entries in a group of the page (a row of its figure: curves a reader
#: tells apart).
MAX_GROUP = 6
#: The plans (``plan=NAME``) and their config files under conf/.
PLANS = {"main": "study", "levers": "levers"}
#: Overrides the study sets itself.
RESERVED = ("policy", "seed", "experiment", "+experiment")
#: At most this many overrides per entry: a longer setting is a preset of conf/experiment/.
MAX_OVERRIDES = 2
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Entry:
    """One entry of a plan: its name (folder, table row), preset, policy file, seeds, overrides."""

    name: str
    policy: str
    seeds: tuple[int, ...]
    overrides: tuple[str, ...] = ()
    preset: str = "paper"


@dataclass
class Unit:
    """One run of the study (entry × seed) and what this sitting does with it."""

    entry: Entry
    seed: int
    cfg: TrainConfig
    overrides: list[str] = field(default_factory=list)
    action: str = "new"  # done | export | resume | reuse | new
    folder: Path | None = None
    run_id: str | None = None
    epoch: int = 0

    @property
    def key(self) -> str:
        return f"{self.entry.name}/seed{self.seed}"


# ----------------------------------------------------------------------------- configuration


def top_key(override: str) -> str:
    """The top-level key an override sets (``env.horizon=20`` -> ``env``)."""
    return override.split("=", 1)[0].lstrip("+~").split(".", 1)[0].strip()


def split_overrides(overrides: Sequence[str]) -> tuple[list[str], list[str]]:
    """``(study overrides, run overrides)``: keys of conf/study.yaml configure the study, every
    other ``KEY=VALUE`` is applied to every training run (``seed``/``policy``/``experiment``
    are the study's to set; sweeps are not allowed)."""
    study, run = [], []
    for ov in overrides:
        require("=" in ov, f"override '{ov}' is not of the form key=value")
        top = top_key(ov)
        if ov.split("=", 1)[0].strip().startswith(f"+{PRESET_GROUP}"):
            top = f"+{PRESET_GROUP}"
        if top in STUDY_KEYS:
            study.append(ov)
            continue
        require(
            top not in RESERVED,
            f"'{ov}': the study sets {top} itself (use seeds=..., entries or only=[...])",
        )
        require(
            len(expand_sweep([ov])) == 1,
            f"'{ov}' is a sweep; the study's runs are given by its entries and seeds",
        )
        run.append(ov)
    return study, run


def parse_seeds(value: Any, where: str) -> tuple[int, ...]:
    """``"0..9"`` (inclusive), ``"0,2"``, ``3`` or a list of integers -> sorted unique seeds."""
    if isinstance(value, int) and not isinstance(value, bool):
        items: list[Any] = [value]
    elif isinstance(value, str):
        items = expand_sweep([f"{where}={value}"])
        items = [ov[0].split("=", 1)[1] for ov in items]
    elif isinstance(value, list | tuple):
        items = list(value)
    else:
        items = []
    try:
        seeds = tuple(sorted({int(s) for s in items if not isinstance(s, bool)}))
    except (TypeError, ValueError):
        seeds = ()
    require(
        bool(seeds) and len(seeds) == len(items) and all(s >= 0 for s in seeds),
        f"{where}={value!r} must be non-empty, distinct integers >= 0 (e.g. 0..9 or [0,1,2])",
    )
    return seeds


def plan_name(overrides: Sequence[str]) -> tuple[str, list[str]]:
    """The plan ``plan=NAME`` chooses (default ``main``) and the other overrides.

    >>> plan_name(["plan=levers", "seeds=0..2"])
    ('levers', ['seeds=0..2'])
    """
    chosen = [ov.split("=", 1)[1].strip() for ov in overrides if ov.split("=", 1)[0] == "plan"]
    require(len(chosen) <= 1, f"one plan at a time: plan= is given {len(chosen)} times")
    name = chosen[0] if chosen else "main"
    require_choice("plan", name, list(PLANS))
    return name, [ov for ov in overrides if ov.split("=", 1)[0] != "plan"]


def load_config(overrides: Sequence[str]) -> tuple[StudyConfig, list[str]]:
    """The typed config of the plan ``plan=NAME`` chooses (conf/study.yaml or conf/levers.yaml,
    + study overrides; its schema checks each key: :class:`~cnfctl.schema.commands.StudyConfig`)
    and the run overrides; ``cfg.plan`` is its name. Checked here: what needs conf/'s options
    and the reference controllers (the entries, the page's groups, the launcher's machine)."""
    name, overrides = plan_name(overrides)
    study_ov, run_ov = split_overrides(overrides)
    cfg = command_config(compose(PLANS[name], study_ov))
    cfg.plan = name
    controller_names(cfg.references)  # an unknown reference: one line
    split_overrides(cfg.extra)  # same rules as the command line
    validate_launcher(cfg.launcher)
    names = [e.name for e in entries(cfg)]  # every entry valid
    bad = [n for g in cfg.ablations or [] for n in g if n not in names]
    require(
        not bad,
        f"ablations: unknown entry {bad[0] if bad else ''!r} (entries: {', '.join(names)})",
    )
    check_groups(cfg.groups or [], names)
    return cfg, run_ov


def check_groups(groups: Any, names: Sequence[str]) -> None:
    """The page's ``groups``: a list of ``{title, entries: {entry: note or null}, headline}``,
    each entry of the plan in at most one, at most :data:`MAX_GROUP` entries a group."""
    require(isinstance(groups, list), f"groups={groups!r} must be a list")
    seen: list[str] = []
    for i, group in enumerate(groups):
        where = f"groups[{i}]"
        require(
            isinstance(group, dict) and set(group) <= {"title", "entries", "headline"}
            and isinstance(group.get("title"), str) and isinstance(group.get("entries"), dict),
            f"{where} must be {{title: TEXT, entries: {{ENTRY: NOTE or null}}, headline: BOOL}}",
        )  # fmt: skip
        members = list(group["entries"])
        require(len(members) <= MAX_GROUP, f"{where}: more than {MAX_GROUP} entries")
        bad = [n for n in members if n not in names or n in seen]
        require(not bad, f"{where}: unknown or repeated entry {bad[0] if bad else ''!r}")
        seen += members


def record_names() -> list[str]:
    """The file name of every plan's record (``record`` of conf/study.yaml, conf/levers.yaml)."""
    from omegaconf import OmegaConf

    return [str(OmegaConf.load(CONF_DIR / f"{config}.yaml")["record"]) for config in PLANS.values()]


def entries(cfg: StudyConfig, selected_only: bool = False) -> list[Entry]:
    """The entries of the plan, in config order (``only``: those to train now)."""
    table = cfg.entries
    require(
        isinstance(table, dict) and bool(table),
        "entries must name at least one entry (name: {preset: paper, policy: cnf_ti})",
    )
    known, presets = group_options("policy"), group_options(PRESET_GROUP)
    out = []
    for name, spec in table.items():
        where = f"entries.{name}"
        require(bool(_NAME.match(str(name))), f"{where}: a name must be a plain folder name")
        require(isinstance(spec, dict), f"{where} must be a mapping {{preset: ..., policy: ...}}")
        unknown = set(spec) - {"preset", "policy", "seeds", "overrides"}
        require(not unknown, f"{where}: unknown key(s) {sorted(unknown)}")
        require_choice(f"{where}.policy", spec.get("policy"), known)
        require_choice(f"{where}.preset", spec.get("preset"), presets)
        ov = spec.get("overrides") or []
        require(
            isinstance(ov, list) and all(isinstance(o, str) and "=" in o for o in ov),
            f"{where}.overrides={ov!r} must be a list of KEY=VALUE overrides",
        )
        require(
            len(ov) <= MAX_OVERRIDES,
            f"{where}.overrides has {len(ov)} items, at most {MAX_OVERRIDES}: name the setting "
            f"as a preset (conf/{PRESET_GROUP}/NAME.yaml)",
        )
        split_overrides(ov)
        seeds = parse_seeds(
            spec.get("seeds", cfg.seeds), f"{where}.seeds" if "seeds" in spec else "seeds"
        )
        out.append(Entry(str(name), str(spec["policy"]), seeds, tuple(ov), str(spec["preset"])))
    only = cfg.only
    if only is not None:
        only = [only] if isinstance(only, str) else list(only)
        names = [e.name for e in out]
        bad = [n for n in only if n not in names]
        require(
            bool(only) and not bad,
            f"only={only!r}: unknown entry {bad[0] if bad else '(empty list)'} "
            f"(choose from: {', '.join(names)})",
        )
        if selected_only:
            out = [e for e in out if e.name in only]
    return out


#: The kinds of target a profile sets (docs/experiments.md, "The study"), in the pages' order.
TARGET_KINDS = ("seeds_above", "steps_to_threshold", "offsets", "offsets_pooled", "heldout_mean")


def expanded_targets(targets: dict[str, Any], names: Sequence[str]) -> dict[str, Any]:
    """The ``targets`` of a plan as the pages check them: ``threshold`` and, per kind, one goal
    ``{policy: NAME, ...}`` for every entry in ``names`` that a profile lists.

    >>> t = {"profiles": {"p": {"entries": ["a", "b"], "offsets": {"at_least": 5}}}}
    >>> expanded_targets(t, ["a"])["offsets"]
    [{'policy': 'a', 'at_least': 5}]
    """
    profiles = targets.get("profiles") or {}
    require(isinstance(profiles, dict), f"targets.profiles={profiles!r} must be a mapping")
    out: dict[str, Any] = {"threshold": targets.get("threshold", 0.9)}
    out.update({kind: [] for kind in TARGET_KINDS})
    for pname, profile in profiles.items():
        unknown = set(profile) - {"entries", *TARGET_KINDS}
        require(not unknown, f"targets.profiles.{pname}: unknown key(s) {sorted(unknown)}")
        for name in profile.get("entries") or []:
            if name in names:
                for kind in TARGET_KINDS:
                    if kind in profile:
                        out[kind].append({"policy": name, **profile[kind]})
    return out


def run_overrides(cfg: StudyConfig, entry: Entry, seed: int, extra: Sequence[str]) -> list[str]:
    """The ``cnfctl train`` overrides of one run of the study."""
    name = [] if entry.name == entry.policy else [f"policy.name={entry.name}"]
    return [
        f"policy={entry.policy}",
        f"+{PRESET_GROUP}={entry.preset}",
        *entry.overrides,
        *cfg.extra,
        *extra,
        *name,
        f"seed={seed}",
        f"experiment={cfg.experiment}",
    ]


def compose_run(cfg: StudyConfig, entry: Entry, seed: int, extra: Sequence[str]) -> TrainConfig:
    """The typed, checked training config of one run, with (a copy of) the study's launcher."""
    import dataclasses

    run = parse(compose("train", run_overrides(cfg, entry, seed, extra)))
    run.launcher = dataclasses.replace(cfg.launcher)  # checked with the study's config
    return launch.absolute_paths(run)


# ----------------------------------------------------------------------------- plan


def run_folders(train_out: Path, experiment: str) -> dict[tuple[str, int], list[Path]]:
    """Run folders of the study's experiment, by ``(policy.name, seed)`` of their config."""
    found: dict[tuple[str, int], list[Path]] = {}
    base = train_out / experiment
    for path in sorted(base.glob(f"*/{runs.CONFIG}")) if base.is_dir() else []:
        data = read_yaml(path)
        try:
            key = (str(data["policy"]["name"]), int(data["seed"]))  # type: ignore[index]
        except (KeyError, TypeError, ValueError):
            continue
        found.setdefault(key, []).append(path.parent)
    return found


#: Keys that do not make an exported run another run: where it ran and was tracked (the MLflow
#: experiment it was trained under, e.g. a lever's, before the plan named it).
SAME_RUN_IGNORES = (*config_diff.MACHINE_KEYS, "experiment")


def _checkpoint_epoch(folder: Path) -> int:
    ckpt = RunFolder(folder).last_checkpoint()
    return int(ckpt.name.split("_")[1]) if ckpt else 0


def _classify(unit: Unit, candidates: list[Path], exports: Path) -> None:
    """Set ``unit.action``: done / export / resume / reuse / new (see the module doc)."""
    dest = exports / unit.entry.name / f"seed{unit.seed}"
    if RunFolder(dest).finished():
        have = RunFolder(dest).read_config() or {}
        diff = config_diff.first_difference(have, as_dict(unit.cfg), SAME_RUN_IGNORES)
        require(
            not diff,
            f"{dest} was trained with another config ({diff}); move it away or restore the "
            "settings",
        )
        unit.action, unit.folder = "done", dest
        return
    matching = []
    for folder in candidates:
        have = RunFolder(folder).read_config() or {}
        diff = config_diff.first_difference(have, as_dict(unit.cfg))
        if diff:
            print(
                f"study: ignoring {folder} for {unit.key}: other config ({diff})", file=sys.stderr
            )
            continue
        matching.append(folder)
    finished = [f for f in matching if RunFolder(f).finished()]
    if finished:
        unit.action, unit.folder = "export", finished[0]
    elif matching:
        best = max(matching, key=lambda f: (_checkpoint_epoch(f), f.name))
        unit.folder, unit.epoch = best, _checkpoint_epoch(best)
        unit.action = "resume" if unit.epoch else "reuse"
    if unit.folder is not None:
        unit.run_id = unit.folder.name


def plan(cfg: StudyConfig, extra: Sequence[str]) -> list[Unit]:
    """Every run of the study in lockstep order (seed by seed across entries), classified."""
    chosen = entries(cfg, selected_only=True)
    units = [
        Unit(e, s, compose_run(cfg, e, s, extra), run_overrides(cfg, e, s, extra))
        for s in sorted({s for e in chosen for s in e.seeds})
        for e in chosen
        if s in e.seeds
    ]
    exports = Path(cfg.results) / "runs"
    found = run_folders(Path(units[0].cfg.train.out), cfg.experiment)
    for unit in units:
        _classify(unit, found.get((unit.entry.name, unit.seed), []), exports)
    return units


def plan_table(units: Sequence[Unit]) -> str:
    """One line per run: what this sitting does with it."""
    what = {
        "done": "done (exported)",
        "export": "finished, export {run}",
        "resume": "resume {run} from epoch {epoch}",
        "reuse": "start {run} (created, never checkpointed)",
        "new": "new run",
    }
    lines = [f"{u.key:<20} {what[u.action].format(run=u.run_id, epoch=u.epoch)}" for u in units]
    return "\n".join(lines) + "\n"

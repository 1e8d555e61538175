"""The study's plan (docs/experiments.md, "The study"): its entries and seeds from
``conf/study.yaml``, the config of each run, and what a sitting does with each (done, export,
resume, reuse or new; :mod:`cnfctl.experiments.study.study`, step 1).
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl import runs
from cnfctl.config import compose, expand_sweep, group_options
from cnfctl.errors import require, require_choice
from cnfctl.experiments.launch import sweep as launch
from cnfctl.experiments.launch.launchers import validate_launcher
from cnfctl.experiments.references import controller_names
from cnfctl.learners.train_config import validate
from cnfctl.runs import RunFolder, read_yaml

#: Top-level keys of conf/study.yaml (overrides of these configure the study itself).
STUDY_KEYS = (
    "launcher",
    "experiment",
    "results",
    "seeds",
    "only",
    "extra",
    "policies",
    "offsets",
    "references",
    "targets",
    "ablations",
)
#: Overrides the study sets itself.
RESERVED = ("policy", "seed", "experiment")
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Entry:
    """One policy of the study: its name (folder, table row), policy file, seeds, overrides."""

    name: str
    policy: str
    seeds: tuple[int, ...]
    overrides: tuple[str, ...] = ()


@dataclass
class Unit:
    """One run of the study (entry × seed) and what this sitting does with it."""

    entry: Entry
    seed: int
    cfg: dict[str, Any]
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
        if top in STUDY_KEYS:
            study.append(ov)
            continue
        require(
            top not in RESERVED,
            f"'{ov}': the study sets {top} itself (use seeds=..., policies or only=[...])",
        )
        require(
            len(expand_sweep([ov])) == 1,
            f"'{ov}' is a sweep; the study's runs are given by policies and seeds",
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


def load_config(overrides: Sequence[str]) -> tuple[dict[str, Any], list[str]]:
    """The resolved study config (conf/study.yaml + study overrides) and the run overrides."""
    from omegaconf import OmegaConf

    study_ov, run_ov = split_overrides(overrides)
    cfg = OmegaConf.to_container(compose("study", study_ov), resolve=True)
    assert isinstance(cfg, dict)
    controller_names(cfg["references"])  # an unknown reference: one line
    for key in ("extra", "offsets"):
        require(
            isinstance(cfg[key], list) and all(isinstance(o, str) and "=" in o for o in cfg[key]),
            f"{key}={cfg[key]!r} must be a list of KEY=VALUE overrides",
        )
    split_overrides(cfg["extra"])  # same rules as the command line
    require(
        isinstance(cfg["experiment"], str) and bool(cfg["experiment"]),
        f"experiment={cfg['experiment']!r} must be a name",
    )
    validate_launcher(cfg["launcher"])
    names = [e.name for e in entries(cfg)]  # every entry valid
    groups = cfg.get("ablations") or []
    require(
        isinstance(groups, list) and all(isinstance(g, list) for g in groups),
        f"ablations={groups!r} must be a list of lists of entry names",
    )
    bad = [n for g in groups for n in g if n not in names]
    require(
        not bad,
        f"ablations: unknown entry {bad[0] if bad else ''!r} (entries: {', '.join(names)})",
    )
    return cfg, run_ov


def entries(cfg: dict[str, Any], selected_only: bool = False) -> list[Entry]:
    """The policy entries of the study config, in config order (``only``: those to train now)."""
    policies = cfg.get("policies")
    require(
        isinstance(policies, dict) and bool(policies),
        "policies must name at least one entry (name: {policy: cnf_ti})",
    )
    known = group_options("policy")
    out = []
    for name, spec in policies.items():
        require(
            bool(_NAME.match(str(name))), f"policies.{name}: a name must be a plain folder name"
        )
        require(isinstance(spec, dict), f"policies.{name} must be a mapping {{policy: ...}}")
        unknown = set(spec) - {"policy", "seeds", "overrides"}
        require(not unknown, f"policies.{name}: unknown key(s) {sorted(unknown)}")
        policy = spec.get("policy")
        require_choice(f"policies.{name}.policy", policy, known)
        seeds_value = spec.get("seeds", cfg["seeds"])
        where = f"policies.{name}.seeds" if "seeds" in spec else "seeds"
        ov = spec.get("overrides") or []
        require(
            isinstance(ov, list) and all(isinstance(o, str) and "=" in o for o in ov),
            f"policies.{name}.overrides={ov!r} must be a list of KEY=VALUE overrides",
        )
        split_overrides(ov)
        out.append(Entry(str(name), str(policy), parse_seeds(seeds_value, where), tuple(ov)))
    only = cfg.get("only")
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


def run_overrides(cfg: dict[str, Any], entry: Entry, seed: int, extra: Sequence[str]) -> list[str]:
    """The ``cnfctl train`` overrides of one run of the study."""
    name = [] if entry.name == entry.policy else [f"policy.name={entry.name}"]
    return [
        f"policy={entry.policy}",
        *entry.overrides,
        *cfg["extra"],
        *extra,
        *name,
        f"seed={seed}",
        f"experiment={cfg['experiment']}",
    ]


def compose_run(cfg: dict[str, Any], entry: Entry, seed: int, extra: Sequence[str]) -> dict:
    """The resolved, validated training config of one run (with the study's launcher)."""
    from omegaconf import OmegaConf

    run = OmegaConf.to_container(
        compose("train", run_overrides(cfg, entry, seed, extra)), resolve=True
    )
    assert isinstance(run, dict)
    run["launcher"] = dict(cfg["launcher"])
    validate(run)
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


def _checkpoint_epoch(folder: Path) -> int:
    ckpt = RunFolder(folder).last_checkpoint()
    return int(ckpt.name.split("_")[1]) if ckpt else 0


def _classify(unit: Unit, candidates: list[Path], exports: Path) -> None:
    """Set ``unit.action``: done / export / resume / reuse / new (see the module doc)."""
    dest = exports / unit.entry.name / f"seed{unit.seed}"
    if RunFolder(dest).finished():
        have = RunFolder(dest).read_config() or {}
        diff = runs.first_difference(have, unit.cfg)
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
        diff = runs.first_difference(have, unit.cfg)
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


def plan(cfg: dict[str, Any], extra: Sequence[str]) -> list[Unit]:
    """Every run of the study in lockstep order (seed by seed across entries), classified."""
    chosen = entries(cfg, selected_only=True)
    units = [
        Unit(e, s, compose_run(cfg, e, s, extra), run_overrides(cfg, e, s, extra))
        for s in sorted({s for e in chosen for s in e.seeds})
        for e in chosen
        if s in e.seeds
    ]
    exports = Path(cfg["results"]) / "runs"
    found = run_folders(Path(units[0].cfg["train"]["out"]), str(cfg["experiment"]))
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

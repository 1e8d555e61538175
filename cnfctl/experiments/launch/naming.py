"""How the runs of ``cnfctl train`` are named and tagged (docs/experiments.md, "Comparing runs in
the MLflow UI"): what tells a run, a sweep or an aggregate apart comes first, names are cut to
:data:`NAME_LIMIT` characters (the full one is the tag ``cnfctl.title``), and the tags the UI
filters and groups by (:data:`NAMING_TAGS`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

from cnfctl import config_diff, tracking
from cnfctl.config import PRESET_GROUP, default_choices, group_options
from cnfctl.schema import TrainConfig

#: A sweep point: its overrides and its typed config.
Point = tuple[Sequence[str], TrainConfig]

#: Overrides that never name a run: where and how it runs, and what the name shows anyway.
UNNAMED_KEYS = (*config_diff.MACHINE_KEYS, "seed", "experiment", "policy.name")
#: The longest run name written [characters]: what the runs table's name column shows. The full
#: name is the run's tag ``cnfctl.title`` and heads its description.
NAME_LIMIT = 40


def cut_name(text: str, limit: int = NAME_LIMIT) -> str:
    """``text`` cut to ``limit`` characters, the cut marked by ``…``."""
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


@functools.cache
def _other_options(group: str) -> frozenset[str]:
    """The options of every config group of conf/train.yaml but ``group``."""
    return frozenset(o for g in default_choices("train") if g != group for o in group_options(g))


def shown_choice(group: str, option: str) -> str:
    """A group choice as a name shows it: the option alone where no other group has an option
    of that name (``gains``; a preset always), else ``group=option`` (``tuned=nn``: a policy
    too).

    >>> shown_choice("exploration", "gains"), shown_choice("tuned", "nn")
    ('gains', 'tuned=nn')
    """
    if group == PRESET_GROUP or option not in _other_options(group):
        return option
    return f"{group}={option}"


def _label_parts(cfg: TrainConfig, overrides: Sequence[str]) -> tuple[list[str], list[str]]:
    """(policy, algorithm and non-default groups; value overrides) of :func:`config_label`."""
    defaults = default_choices("train")
    groups = cfg.group or {}
    head = [cfg.policy.name, cfg.algo.name]
    head += [
        shown_choice(g, str(option))
        for g, option in groups.items()
        if g not in ("policy", "algo", "launcher", "tracking") and option != defaults.get(g)
    ]
    tail = []
    for ov in overrides:
        key = ov.split("=", 1)[0].lstrip("+~")
        if key not in groups and not config_diff.under(key, UNNAMED_KEYS):
            tail.append(ov.lstrip("+~"))
    return head, tail


def config_label(cfg: TrainConfig, overrides: Sequence[str] = ()) -> str:
    """What distinguishes a run's configuration, seed aside: the policy's name, the algorithm,
    the group options that are not the defaults of conf/train.yaml (:func:`shown_choice`), and
    the value overrides
    (``overrides``, e.g. ``flow.layers=0``) that are not about the machine.

    >>> cfg = example(seed=3, group={"policy": "cnf_ti", "algo": "ppo", "exploration": "gains"})
    >>> config_label(cfg, ["exploration=gains", "flow.layers=0", "seed=3", "launcher.jobs=2"])
    'cnf_ti ppo gains flow.layers=0'
    >>> run_title(cfg, ["exploration=gains", "flow.layers=0", "seed=3", "train.epochs=20"])
    'cnf_ti ppo gains s3 flow.layers=0 train.epochs=20'
    >>> run_name(cfg, ["exploration=gains", "flow.layers=0", "seed=3", "train.epochs=20"])
    'cnf_ti ppo gains s3 flow.layers=0 train…'
    """
    head, tail = _label_parts(cfg, overrides)
    return " ".join(head + tail)


def run_title(cfg: TrainConfig, overrides: Sequence[str] = ()) -> str:
    """The full name of a training run: :func:`config_label` with the seed after the policy,
    algorithm and groups (``cnf_ti ppo gains s3 flow.layers=0``)."""
    head, tail = _label_parts(cfg, overrides)
    return " ".join([*head, f"s{cfg.seed}", *tail])


def run_name(cfg: TrainConfig, overrides: Sequence[str] = ()) -> str:
    """The MLflow name of a training run: :func:`run_title` cut to :data:`NAME_LIMIT`."""
    return cut_name(run_title(cfg, overrides))


def seeds_text(points: Sequence[Point]) -> str:
    """The seeds of ``points``: ``seed 3``, ``seeds 0,1``, ``seeds 0-9`` (a range of three or more).

    >>> seeds_text([([], example(seed=s)) for s in (2, 0, 1)])
    'seeds 0-2'
    """
    seeds = sorted({cfg.seed for _, cfg in points})
    contiguous = len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1))
    shown = f"{seeds[0]}-{seeds[-1]}" if contiguous else ",".join(map(str, seeds))
    return f"{'seed' if len(seeds) == 1 else 'seeds'} {shown}"


def sweep_title(points: Sequence[Point]) -> str:
    """The full name of a sweep's parent run, what tells it apart first: one configuration is
    its label with the seeds after the policy, algorithm and groups; several are what tells
    them apart, then the seeds, then what they share.

    >>> sweep_title([(["flow.layers=0"], example(seed=s)) for s in range(10)])
    'cnf_ti ppo seeds 0-9 flow.layers=0'
    >>> cfg, nn = example(), example(policy="nn")
    >>> sweep_title([(["flow.layers=0"], cfg), (["flow.layers=0"], nn)])
    'cnf_ti | nn · seed 0 · ppo flow.layers=0'
    """
    labels = list(dict.fromkeys(config_label(cfg, ov) for ov, cfg in points))
    if len(labels) == 1:
        head, tail = _label_parts(points[0][1], points[0][0])
        return " ".join([*head, seeds_text(points), *tail])
    apart = distinct_labels_of(labels)
    common = [w for w in labels[0].split() if all(w in label.split() for label in labels)]
    return " · ".join(
        x for x in (" | ".join(apart.values()), seeds_text(points), " ".join(common)) if x
    )


def distinct_labels_of(labels: Sequence[str]) -> dict[str, str]:
    """:func:`cnfctl.tracking.distinct_labels` of ``labels``, ``(defaults)`` for a label with
    nothing of its own."""
    return {
        k: "(defaults)" if v == "defaults" else v
        for k, v in tracking.distinct_labels(labels).items()
    }


def sweep_name(points: Sequence[Point]) -> str:
    """The MLflow name of a sweep's parent run: :func:`sweep_title` cut to :data:`NAME_LIMIT`.

    >>> sweep_name([([], example(seed=s)) for s in range(10)])
    'cnf_ti ppo seeds 0-9'
    """
    return cut_name(sweep_title(points))


def aggregate_title(label: str, apart: str, points: Sequence[Point]) -> str:
    """The full name of the aggregate run of configuration ``label`` (what tells it apart in
    its sweep: ``apart``) over its ``points``: that first, then its seeds, then the rest.

    >>> aggregate_title("nn ppo train.epochs=2", "nn", [([], example(seed=s)) for s in (0, 1)])
    'nn · seeds 0,1 · ppo train.epochs=2'
    """
    rest = " ".join(w for w in label.split() if w not in apart.split())
    return " · ".join(x for x in (apart, seeds_text(points), rest) if x)


#: The tags that name a configuration, by which the UI filters and groups (its chart view by
#: ``policy``).
NAMING_TAGS = ("policy", "algo", "exploration", "preset")


def naming_tags(cfg: TrainConfig) -> dict[str, str]:
    """The :data:`NAMING_TAGS` of one config."""
    groups = cfg.group or {}
    return {
        "policy": cfg.policy.name,
        "algo": cfg.algo.name,
        "exploration": str(groups.get("exploration") or ""),
        "preset": str(groups.get(PRESET_GROUP) or ""),  # conf/experiment/
    }


def shared_tags(cfgs: Sequence[TrainConfig]) -> dict[str, str]:
    """The tags of a sweep's parent: each of the :data:`NAMING_TAGS` its configurations share,
    and what they differ in as ``cnfctl.varies`` (``policy: cnf_ti, nn``). A parent of two
    policies carries no ``policy``: it pools none, and the chart view's groups by policy leave
    it out.

    >>> shared_tags([example(policy=p) for p in ("cnf_ti", "nn")])
    {'algo': 'ppo', 'exploration': '', 'preset': '', 'cnfctl.varies': 'policy: cnf_ti, nn'}
    """
    tags = [naming_tags(cfg) for cfg in cfgs]
    values = {k: list(dict.fromkeys(t[k] for t in tags)) for k in NAMING_TAGS}
    out = {k: v[0] for k, v in values.items() if len(v) == 1}
    varies = "; ".join(f"{k}: {', '.join(v)}" for k, v in values.items() if len(v) > 1)
    return {**out, "cnfctl.varies": varies} if varies else out


def example(policy: str = "cnf_ti", algo: str = "ppo", seed: int = 0, **fields: Any) -> TrainConfig:
    """A config holding only what names a run (the doctests' example): ``policy.name``,
    ``algo.name``, ``seed`` and the other top-level ``fields`` (``group``)."""
    from cnfctl.schema import ALGO_SCHEMAS, PolicySettings

    return TrainConfig(
        seed=seed,
        policy=PolicySettings(name=policy),
        algo=ALGO_SCHEMAS[algo](name=algo),
        **{"group": {}, **fields},
    )

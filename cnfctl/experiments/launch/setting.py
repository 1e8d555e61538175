"""Which setting ``cnfctl train`` trains (docs/learning.md, "Presets"): a preset of
conf/experiment/ (given as ``+experiment=NAME``, or the policy's default that ``presets`` of
conf/train.yaml names), or a learner at its defaults (``algo=NAME``); the first line a run prints.
"""

from __future__ import annotations

from collections.abc import Sequence

from cnfctl.config import (
    PRESET_GROUP,
    default_choices,
    expand_sweep,
    first_point,
    group_options,
    preset_override,
    presets,
)
from cnfctl.errors import require_choice


def setting_line(overrides: Sequence[str]) -> str:
    """The first line ``cnfctl train`` prints: the setting each policy of the sweep trains (a
    preset of conf/experiment/, or a learner at its defaults), and how to get the paper's.

    >>> print(setting_line(["policy=cnf_ti,nn", "seed=0..2"]))  # doctest: +ELLIPSIS
    train: cnf_ti: preset recipe (its default: The recipe: ARS ...); nn: preset recipe_nn ...
    >>> print(setting_line(["algo=ars"]))
    train: cnf_ti: ars at its defaults, no preset — the paper's setting: +experiment=paper
    """
    point = [ov for ov in first_point(list(overrides)) if not ov.startswith("policy=")]
    axis = [ov for ov in overrides if ov.startswith("policy=")]
    policies = [job[0].split("=", 1)[1] for job in expand_sweep(axis)] if axis else []
    policies = policies or [str(default_choices("train")["policy"])]
    for policy in policies:
        require_choice("policy", policy, group_options("policy"))
    given = dict(ov.split("=", 1) for ov in point if "=" in ov)
    how = "" if f"+{PRESET_GROUP}" in given else "its default: "
    about, parts, names = presets(), [], set()
    for policy in policies:
        _, name = preset_override("train", [*point, f"policy={policy}"])
        names.add(name)
        if name is not None:
            parts.append(f"{policy}: preset {name} ({how}{about[name].rstrip('.')})")
        else:
            learner = given.get("algo", default_choices("train")["algo"])
            parts.append(f"{policy}: {learner} at its defaults, no preset")
    tail = "" if names == {"paper"} else " — the paper's setting: +experiment=paper"
    return "train: " + "; ".join(parts) + tail

"""Comparing run configs: what a config computes, without where and how it ran
(:data:`MACHINE_KEYS`), and the first key two configs differ in (used by verify, the study's
reuse of finished runs, tune's study fingerprint, run names and exported configs)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

#: Keys of a run's config that say where and how it ran, not what it computes: the tracking
#: store, the launcher (and the group choices naming them), the root of the run folders, the
#: progress bar, the rollout GIF and the processes that step the envs (the same episodes either
#: way). Comparisons of run configs ignore them and exported configs leave them out.
MACHINE_KEYS = (
    "launcher",
    "tracking",
    "group.launcher",
    "group.tracking",
    "train.out",
    "train.progress",
    "train.gif",
    "train.gif_frames",
    "train.workers",
)


def under(key: str, prefixes: Iterable[str]) -> bool:
    """Is the dotted ``key`` one of ``prefixes`` or below one of them?

    >>> under("train.out", ["train.out"]), under("launcher.jobs", ["launcher"])
    (True, True)
    >>> under("train.outer", ["train.out"])
    False
    """
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def comparable(cfg: Mapping[str, Any], ignore: Sequence[str] = MACHINE_KEYS) -> dict[str, Any]:
    """A config flattened (``{"a.b": v}``) without the keys under ``ignore``.

    >>> comparable({"seed": 0, "train": {"out": "/x", "epochs": 2}, "tracking": {"uri": "u"}})
    {'seed': 0, 'train.epochs': 2}
    """
    from cnfctl.config import to_flat_dict

    return {k: v for k, v in to_flat_dict(cfg).items() if not under(k, ignore)}


def first_difference(
    have: Mapping[str, Any],
    want: Mapping[str, Any],
    ignore: Sequence[str] = MACHINE_KEYS,
    common_only: bool = True,
) -> str:
    """``"key: old -> new"`` of the first (sorted) key whose value differs, '' if none does.

    With ``common_only`` only keys present in both count: a key that a newer version of the code
    added (or removed) is taken to keep the old behaviour at its default, so that a study can
    span commits. Otherwise a missing key is ``'(unset)'``.

    >>> first_difference({"algo": {"lr": 1}, "seed": 0}, {"algo": {"lr": 2}})
    'algo.lr: 1 -> 2'
    >>> first_difference({"a": 1}, {"b": 1}, common_only=False)
    "a: 1 -> '(unset)'"

    A number is compared by its value: a saved ``[1000, 150]`` is the typed config's
    ``[1000.0, 150.0]`` (the schema types a list of floats).

    >>> first_difference({"k": [1000, 150], "x": 2}, {"k": [1000.0, 150.0], "x": 2.0})
    ''
    """
    a, b = comparable(have, ignore), comparable(want, ignore)
    keys = set(a) & set(b) if common_only else set(a) | set(b)
    for key in sorted(keys):
        old, new = a.get(key, "(unset)"), b.get(key, "(unset)")
        if old != new and _values(old) != _values(new):
            return f"{key}: {old!r} -> {new!r}"
    return ""


def _values(flat: Any) -> Any:
    """A flattened value as it compares: a list (flattened to its text) as the list."""
    import ast

    if isinstance(flat, str) and flat.startswith("["):
        try:
            return ast.literal_eval(flat)
        except (ValueError, SyntaxError):
            return flat
    return flat


def without_machine_keys(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """A nested copy of a run's config without :data:`MACHINE_KEYS` (what an exported
    ``config.yaml`` keeps: what reproduces the run on any machine).

    >>> without_machine_keys({"seed": 0, "train": {"out": "/x", "epochs": 2}, "launcher": {}})
    {'seed': 0, 'train': {'epochs': 2}}
    """

    def strip(node: Mapping[str, Any], prefix: str) -> dict[str, Any]:
        out = {}
        for k, v in node.items():
            key = f"{prefix}{k}"
            if under(key, MACHINE_KEYS):
                continue
            out[k] = strip(v, key + ".") if isinstance(v, Mapping) else v
        return out

    return strip(cfg, "")

"""Deterministic episodes of a policy, their time-to-insert, and the precise final evaluation on
held-out starts (docs/experiments.md, "Held-out starts").

A *policy* here is anything with ``predict(obs, deterministic=True) -> (action, state)`` (a
trained model, or a reference controller of :mod:`cnfctl.experiments.evaluation.references`);
one with a ``reset_episode()`` method is told where each episode begins.

**Time-to-insert** of an episode: the first step ``t`` (1-based) from which the distance
``|p_s − p_p|`` stays below the success radius ``env.success_threshold`` up to the last step;
``None`` when the episode does not end inserted.

>>> time_to_insert([0.05, 0.009, 0.02, 0.008, 0.007], 0.01)
4
>>> time_to_insert([0.05, 0.02], 0.01) is None
True

**Held-out starts** (``train.heldout_seed + j``, ``j < train.heldout_episodes``, from
``conf/train/default.yaml``): episodes from the training distribution (offset 0, the start
targets perturbed within ``env.start_noise``) whose reset seeds are disjoint from every other
set of starts the project uses: the training seeds (SeedSequence hashes of ``(seed * 1000 + i,
epoch)``), the evaluation starts (``train.eval_seed + j``), the ARS validation starts
(``VALIDATION_SEED + j``) and Table I's (``eval_offsets.seed + j``); ``tests/test_heldout.py``
checks that for the study's plan. The success rate carries its 95 % Wilson interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from cnfctl.errors import is_int, require

if TYPE_CHECKING:
    from cnfctl.schema import LoopSettings

#: Environments stepped in lockstep by a held-out evaluation (one batched policy call per step).
LOCKSTEP = 20
#: The keys a held-out evaluation adds to ``final.json``.
HELDOUT_KEYS = ("heldout_success_rate", "heldout_episodes", "heldout_ci95")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a success rate ``k / n``.

    >>> [round(v, 3) for v in wilson(45, 50)]
    [0.786, 0.957]
    >>> wilson(0, 5)[0], round(wilson(5, 5)[1], 6)
    (0.0, 1.0)
    """
    if n <= 0:
        return math.nan, math.nan
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def time_to_insert(distances: Sequence[float], radius: float) -> int | None:
    """The first step (1-based, ``distances[t - 1]`` after step ``t``) from which every distance
    is below ``radius``; None if the last one is not."""
    if not distances or distances[-1] >= radius:
        return None
    t = len(distances)
    while t > 1 and distances[t - 2] < radius:
        t -= 1
    return t


def rollout(
    model: Any,
    env: Any,
    seed: int,
    offset: float,
    frames: list | None = None,
    every: int = 5,
    options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One deterministic episode from ``reset(seed=seed, options={"offset": offset, **options})``.

    Returns ``success`` and ``distance`` of the last step, the episode ``return``,
    ``time_to_insert`` (steps, None if not inserted), ``steps``, and the start reached
    (``start_dz``: vertical displacement of the socket's and the peg's grasp frame;
    ``start_gap``: ``p_p − p_s`` at the start); with ``frames`` a list, appends a rendered frame
    at the start, every ``every`` steps and at the end.
    """
    obs, info = env.reset(seed=seed, options={"offset": offset, **(options or {})})
    if hasattr(model, "reset_episode"):
        model.reset_episode()
    start = {"start_dz": list(info["start_dz"]), "start_gap": list(info["start_gap"])}
    if frames is not None:
        frames.append(env.render())
    done, ret, distances = False, 0.0, []
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        ret += float(reward)
        distances.append(float(info["distance"]))
        done = terminated or truncated
        if frames is not None and (len(distances) % every == 0 or done):
            frames.append(env.render())
    return {
        "success": bool(info["is_success"]),
        "distance": float(info["distance"]),
        "return": ret,
        "time_to_insert": time_to_insert(distances, float(env.unwrapped.success_threshold)),
        "steps": len(distances),
        **start,
    }


def rollouts(model: Any, envs: list[Any], seeds: Sequence[int], offset: float = 0.0) -> list[dict]:
    """:func:`rollout` from each of ``seeds``, ``len(envs)`` episodes at a time in lockstep:
    one batched ``model.predict`` per step for all of them (a reference controller, which has
    ``reset_episode`` and a state per episode, runs them one after the other)."""
    if hasattr(model, "reset_episode"):
        return [rollout(model, envs[0], s, offset) for s in seeds]
    out: list[dict] = []
    for i in range(0, len(seeds), len(envs)):
        batch = list(seeds[i : i + len(envs)])
        out += _lockstep(model, envs[: len(batch)], batch, offset)
    return out


def batched_act(model: Any, n: int) -> Any:
    """``obs (n, 12) -> actions (n, 6)`` of ``model``'s deterministic policy in one call: a
    parameter-space search model through its own batched mean at its reported parameters (the
    path of its evaluations during training), any other through ``predict``."""
    if hasattr(model, "act") and hasattr(model, "weights"):
        from cnfctl.learners.search.loop import reported_weights

        fn = model.act(reported_weights(model).double().numpy()[None], n)
        return lambda obs: fn(np.asarray(obs, dtype=np.float64))
    return lambda obs: model.predict(obs, deterministic=True)[0]


def _lockstep(model: Any, envs: list[Any], seeds: list[int], offset: float) -> list[dict]:
    resets = [
        env.reset(seed=int(s), options={"offset": offset})
        for env, s in zip(envs, seeds, strict=True)
    ]
    obs = np.stack([o for o, _ in resets])
    eps = [
        {"return": 0.0, "distances": [], "start_dz": list(info["start_dz"]),
         "start_gap": list(info["start_gap"]), "info": info}
        for _, info in resets
    ]  # fmt: skip
    act = batched_act(model, len(envs))
    live = list(range(len(envs)))
    while live:
        actions = act(obs)  # every row (finished episodes' are ignored)
        still = []
        for i in live:
            o, reward, terminated, truncated, info = envs[i].step(actions[i])
            obs[i], e = o, eps[i]
            e["return"] += float(reward)
            e["distances"].append(float(info["distance"]))
            e["info"] = info
            if not (terminated or truncated):
                still.append(i)
        live = still
    radius = float(envs[0].unwrapped.success_threshold)
    return [
        {
            "success": bool(e["info"]["is_success"]),
            "distance": float(e["info"]["distance"]),
            "return": e["return"],
            "time_to_insert": time_to_insert(e["distances"], radius),
            "steps": len(e["distances"]),
            "start_dz": e["start_dz"],
            "start_gap": e["start_gap"],
        }
        for e in eps
    ]


def heldout_seeds(train: Mapping[str, Any]) -> list[int]:
    """Reset seeds of the held-out starts: ``train.heldout_seed + j``, ``j <
    train.heldout_episodes``. ``train`` by key: a training config's typed ``train`` group
    (:class:`~cnfctl.schema.LoopSettings`) or the ``train`` mapping of ``conf/eval_heldout.yaml``,
    which no schema types."""
    return [int(train["heldout_seed"]) + j for j in range(int(train["heldout_episodes"]))]


def summary(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``final.json`` keys of held-out episodes: success rate, number, 95 % Wilson interval.

    >>> summary([{"success": True}] * 9 + [{"success": False}])["heldout_ci95"]
    [0.5958, 0.9821]
    """
    k, n = sum(bool(e["success"]) for e in episodes), len(episodes)
    lo, hi = wilson(k, n)
    return {
        "heldout_success_rate": k / n if n else math.nan,
        "heldout_episodes": n,
        "heldout_ci95": [round(lo, 4), round(hi, 4)],
    }


def evaluate_heldout(model: Any, envs: list[Any], train: LoopSettings) -> list[dict[str, Any]]:
    """The deterministic episodes of ``model`` from the held-out starts (offset 0), in lockstep
    over ``envs`` (:func:`rollouts`)."""
    return rollouts(model, envs, heldout_seeds(train))


def validate_heldout(train: Mapping[str, Any]) -> None:
    """``train.heldout_episodes`` >= 1 and ``train.heldout_seed`` >= 0 (one-line error) of
    ``conf/eval_heldout.yaml``'s ``train`` (a training config's: :class:`~cnfctl.schema.
    LoopSettings`)."""
    n, s = train.get("heldout_episodes"), train.get("heldout_seed")
    require(
        is_int(n) and n >= 1,
        f"train.heldout_episodes={n!r} must be an integer >= 1 (held-out starts per run)",
    )
    require(is_int(s) and s >= 0, f"train.heldout_seed={s!r} must be an integer >= 0")


def mean_time(episodes: list[dict[str, Any]]) -> float:
    """Mean time-to-insert [steps] of the inserted episodes (nan if none)."""
    t = [e["time_to_insert"] for e in episodes if e.get("time_to_insert") is not None]
    return float(np.mean(t)) if t else math.nan

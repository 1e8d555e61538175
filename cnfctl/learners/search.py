"""Parameter-space search (ARS, CMA-ES; docs/learning.md): what its learners share.

Both search the same parameter vector of :class:`~cnfctl.learners.means.MeanPolicy` with whole
deterministic episodes per candidate: this module holds the batched :func:`rollout` of a
population, the epochs of whole updates with ``algo.select=best`` (snapshots, validation on
their own starts), the evaluation, and :class:`SearchLearner`, the
part of the :class:`~cnfctl.learners.base.Learner` that does not depend on the update rule. The
update rules are :class:`cnfctl.learners.ars.Search` and :class:`cnfctl.learners.cma.BatchedCMA`.

One epoch (``train.episodes_per_epoch`` episodes) is ``episodes_per_epoch / (2 n_delta E)``
updates (``E = algo.episodes_per_direction``), so the budget ``epochs × episodes_per_epoch ×
horizon`` is the same for every learner. Selection (``algo.select``): ``last`` reports the final
parameters. ``best``: the search point is kept every ``algo.snapshot_every`` epochs; the last
``algo.select_epochs`` epochs of the budget do no update but each evaluates one of the latest
snapshots on the epoch's episodes from validation starts (the same for every snapshot, disjoint
from the evaluation starts and Table I's); the run reports the snapshot with the best validation
success (then return). Those episodes are part of the budget. Their shared configuration
(``algo.n_delta``, ``episodes_per_direction``, ``starts``, ``select``, ``search``) is checked by
:mod:`cnfctl.learners.search_config`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch

from cnfctl.envs.workers import each, reset_from
from cnfctl.learners.base import Config, Row
from cnfctl.learners.search_config import episodes_per_update, updates_per_epoch, validation_epochs
from cnfctl.learners.stop import STOP
from cnfctl.learners.strata import validation_seeds

if TYPE_CHECKING:
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecEnv


class Search(Protocol):
    """What the epochs need of a parameter-space search model (a ``Search``)."""

    weights: torch.Tensor
    policy: Any
    env: Any
    logger: Any
    num_timesteps: int
    _n_updates: int
    last_episodes: list[dict[str, float]]
    stop: Any
    selection: dict[str, Any]

    def act(self, weights: np.ndarray, per: int) -> Any: ...

    def _do_one_update(self, callback: Any, async_eval: Any) -> None: ...

    def _update_current_progress_remaining(self, num_timesteps: int, total: int) -> None: ...

    def save(self, path: Path) -> None: ...


#: Validation episode j of a run starts from ``reset(seed=VALIDATION_SEED + j)``: disjoint from the
#: training seeds (SeedSequence hashes), the evaluation starts (``train.eval_seed`` + j, 10^6 by
#: default) and Table I's (``eval_offsets.seed`` + j).
VALIDATION_SEED = 2_000_000


class Stopped(Exception):
    """A stop was requested during a rollout (the update in progress is discarded)."""


# ----------------------------------------------------------------------------- config


def n_envs(cfg: Config) -> int:
    """Environments a search steps in lockstep: one per episode of an update (and at least
    ``train.eval_episodes`` for the evaluation)."""
    return max(episodes_per_update(cfg), int(cfg["train"]["eval_episodes"]))


# ----------------------------------------------------------------------------- rollouts


@dataclass
class Rollout:
    """The outcome of a batch of deterministic episodes."""

    returns: np.ndarray  # (N,) episode returns
    steps: int  # env steps taken (all episodes)
    episodes: list[dict[str, float]] = field(default_factory=list)  # per episode: return, success
    obs_sum: np.ndarray | None = None  # sums of the observations seen (for ARS V2 statistics)
    obs_sumsq: np.ndarray | None = None


def rollout(envs: list[Any], act: Any, seeds: list[int], stop: Any = None) -> Rollout:
    """One deterministic episode per seed, env ``i`` from ``reset(seed=seeds[i])``, in lockstep.

    ``act(obs)`` maps the stacked observations (N, 12) of all episodes to actions (N, 6) in one
    call (finished episodes' rows are computed and ignored). ``stop()`` is polled every step; if
    it returns True, :class:`Stopped` is raised. Envs in worker processes (``train.workers``)
    step their shares at once (:func:`cnfctl.envs.workers.each`).
    """
    n = len(seeds)
    first = each(envs[:n], reset_from, [(int(s),) for s in seeds])
    obs = np.stack([o for o, _ in first]).astype(np.float64)
    active = np.ones(n, dtype=bool)
    ret = np.zeros(n)
    terms: list[dict[str, float]] = [{} for _ in range(n)]
    episodes: list[dict[str, float] | None] = [None] * n
    obs_sum, obs_sumsq, steps = obs.sum(0), np.square(obs).sum(0), 0
    while active.any():
        if stop is not None and stop():
            raise Stopped
        actions = act(obs)
        idx = np.flatnonzero(active)
        steps_now = each([envs[i] for i in idx], "step", [(actions[i],) for i in idx])
        for i, (o, r, terminated, truncated, info) in zip(idx, steps_now, strict=True):
            obs[i] = o
            ret[i] += r
            steps += 1
            for k, v in info.get("reward_terms", {}).items():
                terms[i][k] = terms[i].get(k, 0.0) + float(v)
            if terminated or truncated:
                active[i] = False
                episodes[i] = {
                    "return": float(ret[i]),
                    "success": float(bool(info.get("is_success", False))),
                    "final_distance": float(info.get("distance", math.nan)),
                    "blowup": float(bool(info.get("physics_blowup", False))),
                    **{f"reward_{k}": v for k, v in terms[i].items()},
                }
        live = obs[active]
        obs_sum += live.sum(0)
        obs_sumsq += np.square(live).sum(0)
    return Rollout(ret, steps, [e for e in episodes if e is not None], obs_sum, obs_sumsq)


# ----------------------------------------------------------------------------- epochs


def evaluate(
    model: Search, envs: list[Any], episodes: int, seed0: int, weights: Any = None
) -> Rollout:
    """Deterministic episodes of the parameters ``weights`` (default: the current search point)
    from ``reset(seed=seed0 + j)``, all in lockstep."""
    w = (model.weights if weights is None else weights).detach().double().numpy()[None]
    return rollout(envs[:episodes], model.act(w, episodes), [seed0 + j for j in range(episodes)])


def run_epoch(model: Search, cfg: Config, epoch: int, stop: Any) -> Row | None:
    """Epoch ``epoch`` (1-based): its ARS updates; the epoch's metrics row (None if stopped, and
    the model as it was)."""
    per_epoch_updates = updates_per_epoch(cfg)
    budget = (
        int(cfg["train"]["epochs"])
        * int(cfg["train"]["episodes_per_epoch"])
        * int(cfg["env"]["horizon"])
    )
    before = (
        model.weights.clone(),
        {k: v.clone() for k, v in model.policy.state_dict().items()},
        model.num_timesteps,
        model._n_updates,
        dict(getattr(model, "selection", None) or {}),
    )
    model.last_episodes = []
    model.stop = stop
    steps0 = model.num_timesteps
    t0 = time.perf_counter()
    validating = epoch > int(cfg["train"]["epochs"]) - validation_epochs(cfg)
    try:
        if validating:
            row = _validation_epoch(model, cfg, epoch)
        else:
            for _ in range(per_epoch_updates):
                model._update_current_progress_remaining(model.num_timesteps, budget)
                model._do_one_update(None, None)
            row = _epoch_row(model, epoch, model.last_episodes)
            _keep_snapshot(model, cfg, epoch)
        rollout_s = time.perf_counter() - t0
    except Stopped:
        weights, state, steps, updates, selection = before
        model.weights = weights
        model.policy.load_state_dict(state)
        model.num_timesteps, model._n_updates = steps, updates
        model.selection = selection
        return None
    finally:
        model.stop = None
    elapsed = time.perf_counter() - t0
    row["env_steps"] = model.num_timesteps
    row["env_steps_per_s"] = (model.num_timesteps - steps0) / elapsed if elapsed > 0 else math.nan
    row["rollout_s"] = rollout_s
    row["update_s"] = elapsed - rollout_s
    return row


def _keep_snapshot(model: Search, cfg: Config, epoch: int) -> None:
    """``select=best``: keep the search point every ``snapshot_every`` epochs (the latest
    ``select_epochs`` of them)."""
    n = validation_epochs(cfg)
    if n == 0 or epoch % int(cfg["algo"]["snapshot_every"]):
        return
    selection = getattr(model, "selection", None) or {}
    snapshots = [*selection.get("snapshots", []), (epoch, model.weights.clone())][-n:]
    model.selection = {**selection, "snapshots": snapshots}


def _validation_epoch(model: Search, cfg: Config, epoch: int) -> Row:
    """One of the last ``select_epochs`` epochs: the next snapshot on the validation starts;
    the best so far (validation success, then return) becomes the reported parameters."""
    selection = dict(model.selection)
    k = epoch - (int(cfg["train"]["epochs"]) - validation_epochs(cfg)) - 1
    snap_epoch, weights = selection["snapshots"][k]
    n = int(cfg["train"]["episodes_per_epoch"])
    out = rollout(
        model.env.envs[:n],
        model.act(weights.double().numpy()[None], n),
        validation_seeds(cfg["algo"]["validation_starts"], VALIDATION_SEED, n),
        model.stop,
    )
    model.num_timesteps += out.steps
    score = (float(np.mean([e["success"] for e in out.episodes])), float(np.mean(out.returns)))
    best = selection.get("best")
    if best is None or score > tuple(best["score"]):
        selection["best"] = {"score": list(score), "weights": weights, "epoch": snap_epoch}
    model.selection = selection
    return {
        "epoch": epoch,
        "return_mean": math.nan,  # no training episodes in a validation epoch
        "success_rate": math.nan,
        "validation_success_rate": score[0],
        "validation_return": score[1],
        "validated_epoch": snap_epoch,
        "best_epoch": selection["best"]["epoch"],
        "episodes": len(out.episodes),
    }


def reported_weights(model: Search) -> torch.Tensor:
    """The parameters a run reports: with ``select=best`` the best validated snapshot once one
    is validated, else the search point."""
    best = (getattr(model, "selection", None) or {}).get("best")
    return model.weights if best is None else best["weights"]


def encode_selection(selection: dict[str, Any] | None) -> dict[str, Any] | None:
    """``algo.select``'s state (snapshots, the best validated one) as plain JSON: saved as a
    model's ``selection_state`` and read back without unpickling (:func:`decode_selection`).

    >>> sel = {"snapshots": [(5, torch.tensor([0.1, -2.0]))], "best": None}
    >>> back = decode_selection(encode_selection(sel))
    >>> back["snapshots"][0][0], bool((back["snapshots"][0][1] == sel["snapshots"][0][1]).all())
    (5, True)
    """
    if selection is None:
        return None
    out: dict[str, Any] = {}
    if "snapshots" in selection:
        out["snapshots"] = [[int(e), _tensor_json(w)] for e, w in selection["snapshots"]]
    if "best" in selection:
        best = selection["best"]
        out["best"] = best and {**best, "weights": _tensor_json(best["weights"])}
    return out


def decode_selection(state: dict[str, Any] | None) -> dict[str, Any] | None:
    """The selection :func:`encode_selection` wrote, bit for bit."""
    if state is None:
        return None
    out: dict[str, Any] = {}
    if "snapshots" in state:
        out["snapshots"] = [(int(e), _json_tensor(w)) for e, w in state["snapshots"]]
    if "best" in state:
        best = state["best"]
        out["best"] = best and {**best, "weights": _json_tensor(best["weights"])}
    return out


_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _tensor_json(t: torch.Tensor) -> dict[str, Any]:
    return {"dtype": str(t.dtype).removeprefix("torch."), "values": t.tolist()}


def _json_tensor(d: dict[str, Any]) -> torch.Tensor:
    return torch.tensor(d["values"], dtype=_DTYPES[d["dtype"]])


def _epoch_row(model: Search, epoch: int, episodes: list[dict[str, float]]) -> Row:
    row: Row = {"epoch": epoch}
    keys = ["return", "success", "final_distance", "blowup"] + sorted(
        {k for ep in episodes for k in ep if k.startswith("reward_")}
    )
    names = {"return": "return_mean", "success": "success_rate", "blowup": "blowups"}
    for k in keys:
        vals = [ep[k] for ep in episodes if k in ep]
        agg = np.sum if k == "blowup" else np.mean
        row[names.get(k, k)] = float(agg(vals)) if vals else math.nan
    logged = model.logger.name_to_value
    for ours, sb3 in (
        ("step_size", "train/step_size"),
        ("return_std", "rollout/return_std"),
        ("delta_std", "train/delta_std"),
        ("learning_rate", "train/learning_rate"),
    ):
        row[ours] = float(logged.get(sb3, math.nan))
    row["weights_norm"] = float(model.weights.norm())
    row["episodes"] = len(episodes)
    return row


def evaluate_model(model: Search, vec_env: VecEnv, cfg: Config) -> dict[str, float]:
    """Deterministic evaluation of the parameters the run would report now
    (:func:`reported_weights`) on the ``train.eval_episodes`` evaluation starts."""
    t = cfg["train"]
    out = evaluate(
        model, vec_env.envs, int(t["eval_episodes"]), int(t["eval_seed"]), reported_weights(model)
    )
    return {
        "eval_success_rate": float(np.mean([e["success"] for e in out.episodes])),
        "eval_return": float(np.mean(out.returns)),
        "eval_final_distance": float(np.mean([e["final_distance"] for e in out.episodes])),
    }


class SearchLearner:
    """What the learners of parameter-space search share (module doc); a subclass adds its
    ``name``, ``validate``, ``build`` and ``load`` (:class:`~cnfctl.learners.base.Learner`)."""

    name = ""
    #: resuming needs the selection: saved as JSON (selection_state) since it is not a pickle
    resume_state: dict[str, str] = {"selection": "selection_state"}  # noqa: RUF012 - read only

    def n_envs(self, cfg: Config) -> int:
        return n_envs(cfg)

    def wrap_env(self, cfg: Config, env: gym.Env) -> gym.Env:  # noqa: ARG002
        """A search sums the rewards of whole episodes: the env as it is."""
        return env

    def train_epoch(self, model: Search, vec_env: VecEnv, cfg: Config, epoch: int) -> Row | None:  # noqa: ARG002
        """Epoch ``epoch`` (1-based, :func:`run_epoch`), stoppable by a signal."""
        return run_epoch(model, cfg, epoch, STOP.requested)

    def evaluate(self, model: Search, vec_env: VecEnv, cfg: Config) -> dict[str, float]:
        return evaluate_model(model, vec_env, cfg)

    def finalize(self, model: Search) -> None:
        """Load the reported parameters into the policy (what ``model.zip`` keeps)."""
        model.weights = reported_weights(model).clone()
        model.policy.load_from_vector(model.weights.cpu())

    def save(self, model: Search, path: Path) -> None:
        model.save(path)

"""Parameter-space search (ARS, CMA-ES; docs/learning.md): the one loop, top to bottom.

A search keeps one parameter vector ``w`` of the policy's mean (:class:`~cnfctl.learners.policies.
means.MeanPolicy`), the search point, and moves it with whole deterministic episodes of perturbed
copies of it. One update (:func:`update`) is

    asked = strategy.ask(model, progress)       # P = 2 n_delta candidates w_p (rows)
    R = fitness(model, asked.candidates)         # R_p: candidate p's return over E episodes
    w, logged = strategy.tell(model, asked, R)   # the new search point

with ``E = algo.episodes_per_direction`` and ``progress`` the share of the budget left (1 -> 0).
The update rule is the :class:`Strategy`: ARS's step (L1, docs/learning.md;
:class:`cnfctl.learners.search.ars.ARS`) or one CMA-ES generation through the ``cma`` package's
ask/tell (:class:`cnfctl.learners.search.cma.CMA`). :func:`fitness` runs the ``P × E`` episodes in
lockstep (:func:`rollout`, one environment each, one batched call of :class:`~cnfctl.learners.
search.population.PopulationMean` per env step), from the start states of :func:`start_seeds`.

One epoch (``train.episodes_per_epoch`` episodes) is ``episodes_per_epoch / (2 n_delta E)``
updates, so the budget ``epochs × episodes_per_epoch × horizon`` is the same for every learner.
Selection (``algo.select``): ``last`` reports the final parameters. ``best``: the search point is
kept every ``algo.snapshot_every`` epochs; the last ``algo.select_epochs`` epochs of the budget do
no update but each evaluates one of the latest snapshots on the epoch's episodes from validation
starts (the same for every snapshot, disjoint from the evaluation starts and Table I's); the run
reports the snapshot with the best validation success (then return). Those episodes are part of
the budget. The shared configuration (``algo.n_delta``, ``episodes_per_direction``, ``starts``,
``select``, ``search``) is typed and checked by :class:`cnfctl.schema.SearchSettings`; what a
model.zip holds: :mod:`cnfctl.learners.search.model_zip`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch

from cnfctl import trust
from cnfctl.envs.workers import each, reset_from
from cnfctl.learners import safe_load
from cnfctl.learners.base import Row
from cnfctl.learners.epochs import epoch_seed
from cnfctl.learners.search import model_zip
from cnfctl.learners.search.strata import stratified_seeds, validation_seeds
from cnfctl.learners.stop import STOP
from cnfctl.schema import TrainConfig

if TYPE_CHECKING:
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecEnv


#: Validation episode j of a run starts from ``reset(seed=VALIDATION_SEED + j)``: disjoint from the
#: training seeds (SeedSequence hashes), the evaluation starts (``train.eval_seed`` + j, 10^6 by
#: default) and Table I's (``eval_offsets.seed`` + j).
VALIDATION_SEED = 2_000_000


class Stopped(Exception):
    """A stop was requested during a rollout (the update in progress is discarded)."""


# ----------------------------------------------------------------------------- the model


@dataclass
class Asked:
    """The candidates of one update (P rows of ``n`` parameters) and what the strategy's
    ``tell`` needs of its ``ask``."""

    candidates: torch.Tensor
    memo: dict[str, Any] = field(default_factory=dict)


class Strategy(Protocol):
    """An update rule of the search: ask for candidates, be told their fitness."""

    def ask(self, model: SearchModel, progress: float) -> Asked:
        """The ``2 n_delta`` candidates of the next update (``progress``: budget left, 1 -> 0)."""
        ...

    def tell(
        self, model: SearchModel, asked: Asked, returns: np.ndarray
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The new search point from the candidates' returns ``R_p``, and the values to log
        (``delta_std``, ``learning_rate``, ``step_size``, ``return_std``: those it has)."""
        ...

    def saved(self) -> dict[str, Any]:
        """Its state as plain JSON entries of model.zip's ``data``."""
        ...

    def restore(self, model: SearchModel, start: torch.Tensor, data: dict[str, Any]) -> None:
        """Its state from ``data`` (:meth:`saved`'s entries; with ``trust=true`` also what SB3
        pickled), ``start`` being the run's first search point."""
        ...


class SearchModel:
    """A parameter-space search in progress: the policy, its search point ``weights`` (the
    policy's parameters as one vector), the counters, the selection and the :class:`Strategy`.

    ``env`` is a VecEnv whose ``envs`` are stepped directly, one candidate episode each.
    """

    def __init__(
        self,
        policy: Any,
        policy_kwargs: dict[str, Any],
        env: Any,
        strategy: Strategy | None,
        cfg: TrainConfig | None,
    ) -> None:
        from cnfctl.learners.search.population import PopulationMean

        self.policy, self.policy_kwargs = policy, policy_kwargs
        self.env, self.strategy = env, strategy
        params = list(policy.parameters())
        self.weights = (
            torch.nn.utils.parameters_to_vector(params).detach() if params else torch.zeros(0)
        )
        self.population = PopulationMean(policy.mean, policy.searched())
        a = None if cfg is None else cfg.algo  # None: a model played without its run's config
        self.run_seed = 0 if cfg is None else cfg.seed
        self.n_delta = 0 if a is None else a.n_delta
        self.episodes = 1 if a is None else a.episodes_per_direction
        self.starts = "paired" if a is None else a.starts
        self.num_timesteps = 0
        self.n_updates = 0
        self.selection: dict[str, Any] | None = None
        self.logged: dict[str, float] = {}  # the last update's step size, spreads, ...
        self.last_episodes: list[dict[str, float]] = []  # the epoch's candidate episodes
        self.stop: Callable[[], bool] | None = None

    def predict(self, observation: np.ndarray, deterministic: bool = True) -> tuple[Any, Any]:
        """The policy's action of ``observation`` (deterministic: the mean, the controller)."""
        return self.policy.predict(observation, deterministic=deterministic)

    def act(self, weights: np.ndarray, per: int) -> Callable[[np.ndarray], np.ndarray]:
        """``obs (N, 12) -> actions (N, 6)`` for candidates ``weights`` (P, n), ``per`` = N / P
        consecutive rows each."""
        policy = self.policy
        mean = policy.obs_mean.double().numpy()
        std = np.sqrt(policy.obs_var.double().numpy() + 1e-8)
        norm = policy.normalize_observations
        P = weights.shape[0]

        def fn(obs: np.ndarray) -> np.ndarray:
            o = (obs - mean) / std if norm else obs
            return self.population(weights, o.reshape(P, per, -1)).reshape(P * per, -1)

        return fn

    def save(self, path: Path) -> None:
        """Write the model to the zip ``path`` (:func:`cnfctl.learners.search.model_zip.save`)."""
        model_zip.save(self, path)


def build(cfg: TrainConfig, vec_env: VecEnv, strategy: Strategy | None) -> SearchModel:
    """A fresh model of the run's policy with ``strategy``, the random generators seeded by
    ``seed`` first (python, numpy, torch, as SB3 seeds them, then the spaces and ``vec_env``)."""
    from stable_baselines3.common.utils import set_random_seed

    from cnfctl.learners.policies.means import MeanPolicy

    seed = cfg.seed
    set_random_seed(seed)
    vec_env.action_space.seed(seed)
    vec_env.seed(seed)
    kwargs = policy_kwargs(cfg)
    policy = MeanPolicy(vec_env.observation_space, vec_env.action_space, **kwargs)
    return SearchModel(policy, kwargs, vec_env, strategy, cfg)


def policy_kwargs(cfg: TrainConfig) -> dict[str, Any]:
    """Keyword arguments of :class:`~cnfctl.learners.policies.means.MeanPolicy` from
    ``policy.*``, ``flow.*``, ``controller.*``, ``algo.normalize_observations`` and
    ``algo.search``."""
    from cnfctl.learners.policies.means import CNFSpec

    kind, a = cfg.policy.kind, cfg.algo
    base = {
        "kind": kind,
        "normalize_observations": a.normalize_observations,
        "search": a.search,
    }
    if kind == "mlp":
        return {
            **base,
            "net_arch": [int(w) for w in cfg.policy.net_arch],
            "activation": cfg.policy.activation,
        }
    return {**base, **CNFSpec.from_config(cfg).kwargs()}


def load(
    path: Path, vec_env: VecEnv | None, cfg: TrainConfig | None, strategy: Strategy | None
) -> SearchModel:
    """A saved model (``model.zip``, also of an older cnfctl) on the CPU: rebuilt from the run's
    config ``cfg`` and the zip's tensors, counters and JSON state, nothing unpickled; with
    ``trust=true`` its data read by SB3 (unpickled), which needs no ``cfg``."""
    if trust.trusted():
        data, state = model_zip.read_trusted(path)
    else:
        cfg = safe_load.config_of(path, cfg)
        data, state = model_zip.read_safe(path)
        data = {**dict.fromkeys(state.pickled), **data}  # a pickled entry: its name, no value
    if cfg is None:  # trust=true without the run's config: the policy as SB3 pickled it
        kwargs = data["policy_kwargs"]
        policy = data["policy_class"](data["observation_space"], data["action_space"], **kwargs)
        model = SearchModel(policy, kwargs, None, None, None)
    else:
        model = build(cfg, vec_env if vec_env is not None else safe_load.spaces_env(cfg), strategy)
    start = model.weights.clone()
    model_zip.restore(model, data, state)
    if model.strategy is not None:
        model.strategy.restore(model, start, data)
    return model


# ----------------------------------------------------------------------------- one update


def update(model: SearchModel, progress: float) -> None:
    """One update of the search point (the module doc), ``progress`` of the budget left."""
    asked = model.strategy.ask(model, progress)
    with torch.no_grad():
        returns = fitness(model, asked.candidates)
    model.weights, logged = model.strategy.tell(model, asked, returns)
    model.policy.load_from_vector(model.weights.cpu())
    model.logged.update(logged)
    model.n_updates += 1


def fitness(model: SearchModel, candidates: torch.Tensor) -> np.ndarray:
    """``R_p``: the returns of candidate ``p`` (row of ``candidates``) summed over its ``E``
    episodes, all ``P × E`` in lockstep from :func:`start_seeds`; the observations seen update
    the policy's statistics (``algo.normalize_observations``)."""
    E, P = model.episodes, candidates.shape[0]
    seeds = start_seeds(model.run_seed, model.n_delta, E, model.n_updates + 1, model.starts)
    weights = candidates.detach().double().numpy()
    out = rollout(model.env.envs, model.act(weights, E), seeds, model.stop)
    model.num_timesteps += out.steps
    model.last_episodes.extend(out.episodes)
    if model.policy.normalize_observations:
        update_observation_statistics(model.policy, out)
    returns = out.returns.reshape(P, E).sum(1)
    if not np.isfinite(returns).all():  # blown-up episodes end finite: this is a bug
        raise FloatingPointError("a candidate's return is not finite; no update is made")
    return returns


def start_seeds(run_seed: int, n_delta: int, E: int, update: int, starts: str) -> list[int]:
    """Reset seeds of the ``2 n_delta × E`` candidate episodes of update ``update`` (1-based):
    candidate p (p < n_delta: +δ_p, else −δ_{p − n_delta}), episode e starts from
    ``epoch_seed(run_seed, j E + e, update)`` with ``j = p mod n_delta`` (``starts="paired"``:
    + and − from the same states); ``"shared"``: every candidate gets the same E starts;
    ``"stratified"``: as paired, the ``n_delta × E`` starts stratified over the start square."""
    pop = 2 * n_delta
    if starts == "stratified":
        own = stratified_seeds([run_seed, update], n_delta * E)
        return [own[(p % n_delta) * E + e] for p in range(pop) for e in range(E)]
    shared = starts == "shared"
    return [
        epoch_seed(run_seed, e if shared else (p % n_delta) * E + e, update)
        for p in range(pop)
        for e in range(E)
    ]


def update_observation_statistics(policy: Any, out: Rollout) -> None:
    """Merge the rollout's observation moments into the policy's running statistics (ARS V2)."""
    n_new = out.steps + len(out.returns)
    mean_new = out.obs_sum / n_new
    var_new = out.obs_sumsq / n_new - mean_new**2
    n_old = float(policy.obs_count)
    mean_old, var_old = policy.obs_mean.double().numpy(), policy.obs_var.double().numpy()
    if n_old == 0:
        var_old = np.zeros_like(var_old)
    total = n_old + n_new
    delta = mean_new - mean_old
    mean = mean_old + delta * n_new / total
    var = (var_old * n_old + var_new * n_new + delta**2 * n_old * n_new / total) / total
    with torch.no_grad():
        policy.obs_mean.copy_(torch.as_tensor(mean))
        policy.obs_var.copy_(torch.as_tensor(np.maximum(var, 1e-8)))
        policy.obs_count.fill_(total)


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


def run_epoch(model: SearchModel, cfg: TrainConfig, epoch: int, stop: Any) -> Row | None:
    """Epoch ``epoch`` (1-based): its updates (or, in the last ``select_epochs``, one snapshot's
    validation); the epoch's metrics row (None if stopped, and the model as it was)."""
    t = cfg.train
    budget = t.epochs * t.episodes_per_epoch * cfg.env.horizon
    before = (
        model.weights.clone(),
        {k: v.clone() for k, v in model.policy.state_dict().items()},
        model.num_timesteps,
        model.n_updates,
        dict(model.selection or {}),
    )
    model.last_episodes = []
    model.stop = stop
    steps0 = model.num_timesteps
    t0 = time.perf_counter()
    try:
        if epoch > t.epochs - cfg.algo.validation_epochs():
            row = _validation_epoch(model, cfg, epoch)
        else:
            for _ in range(updates_per_epoch(cfg)):
                update(model, 1.0 - float(model.num_timesteps) / float(budget))
            row = _epoch_row(model, epoch, model.last_episodes)
            _keep_snapshot(model, cfg, epoch)
        rollout_s = time.perf_counter() - t0
    except Stopped:
        weights, state, steps, updates, selection = before
        model.weights = weights
        model.policy.load_state_dict(state)
        model.num_timesteps, model.n_updates = steps, updates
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


def _epoch_row(model: SearchModel, epoch: int, episodes: list[dict[str, float]]) -> Row:
    row: Row = {"epoch": epoch}
    keys = ["return", "success", "final_distance", "blowup"] + sorted(
        {k for ep in episodes for k in ep if k.startswith("reward_")}
    )
    names = {"return": "return_mean", "success": "success_rate", "blowup": "blowups"}
    for k in keys:
        vals = [ep[k] for ep in episodes if k in ep]
        agg = np.sum if k == "blowup" else np.mean
        row[names.get(k, k)] = float(agg(vals)) if vals else math.nan
    for k in ("step_size", "return_std", "delta_std", "learning_rate"):
        row[k] = float(model.logged.get(k, math.nan))
    row["weights_norm"] = float(model.weights.norm())
    row["episodes"] = len(episodes)
    return row


def _keep_snapshot(model: SearchModel, cfg: TrainConfig, epoch: int) -> None:
    """``select=best``: keep the search point every ``snapshot_every`` epochs (the latest
    ``select_epochs`` of them)."""
    n = cfg.algo.validation_epochs()
    if n == 0 or epoch % cfg.algo.snapshot_every:
        return
    selection = model.selection or {}
    snapshots = [*selection.get("snapshots", []), (epoch, model.weights.clone())][-n:]
    model.selection = {**selection, "snapshots": snapshots}


def _validation_epoch(model: SearchModel, cfg: TrainConfig, epoch: int) -> Row:
    """One of the last ``select_epochs`` epochs: the next snapshot on the validation starts;
    the best so far (validation success, then return) becomes the reported parameters."""
    selection = dict(model.selection or {})
    k = epoch - (cfg.train.epochs - cfg.algo.validation_epochs()) - 1
    snap_epoch, weights = selection["snapshots"][k]
    n = cfg.train.episodes_per_epoch
    out = rollout(
        model.env.envs[:n],
        model.act(weights.double().numpy()[None], n),
        validation_seeds(cfg.algo.validation_starts, VALIDATION_SEED, n),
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


def reported_weights(model: SearchModel) -> torch.Tensor:
    """The parameters a run reports: with ``select=best`` the best validated snapshot once one
    is validated, else the search point."""
    best = (model.selection or {}).get("best")
    return model.weights if best is None else best["weights"]


# ----------------------------------------------------------------------------- evaluation


def evaluate(
    model: SearchModel, envs: list[Any], episodes: int, seed0: int, weights: Any = None
) -> Rollout:
    """Deterministic episodes of the parameters ``weights`` (default: the current search point)
    from ``reset(seed=seed0 + j)``, all in lockstep."""
    w = (model.weights if weights is None else weights).detach().double().numpy()[None]
    return rollout(envs[:episodes], model.act(w, episodes), [seed0 + j for j in range(episodes)])


def evaluate_model(model: SearchModel, vec_env: VecEnv, cfg: TrainConfig) -> dict[str, float]:
    """Deterministic evaluation of the parameters the run would report now
    (:func:`reported_weights`) on the ``train.eval_episodes`` evaluation starts."""
    t = cfg.train
    out = evaluate(model, vec_env.envs, t.eval_episodes, t.eval_seed, reported_weights(model))
    return {
        "eval_success_rate": float(np.mean([e["success"] for e in out.episodes])),
        "eval_return": float(np.mean(out.returns)),
        "eval_final_distance": float(np.mean([e["final_distance"] for e in out.episodes])),
    }


# ----------------------------------------------------------------------------- the learner


def n_envs(cfg: TrainConfig) -> int:
    """Environments a search steps in lockstep: one per episode of an update (and at least
    ``train.eval_episodes`` for the evaluation)."""
    return max(cfg.algo.episodes_per_update(), cfg.train.eval_episodes)


def updates_per_epoch(cfg: TrainConfig) -> int:
    """The updates of one training epoch: ``train.episodes_per_epoch`` over the episodes of one
    update (:meth:`~cnfctl.schema.SearchSettings.episodes_per_update`)."""
    return cfg.train.episodes_per_epoch // cfg.algo.episodes_per_update()


@dataclass(frozen=True)
class SearchLearner:
    """The :class:`~cnfctl.learners.base.Learner` of a parameter-space search: this module's
    loop with the update rule ``strategy(cfg)``."""

    name: str
    strategy: Callable[[TrainConfig], Strategy]
    #: resuming needs the selection (and the strategy's state): saved as JSON, not a pickle
    resume_state: dict[str, str] = field(
        default_factory=lambda: {"selection": model_zip.JSON_COPIES["selection"]}
    )

    def n_envs(self, cfg: TrainConfig) -> int:
        return n_envs(cfg)

    def wrap_env(self, cfg: TrainConfig, env: gym.Env) -> gym.Env:  # noqa: ARG002
        """A search sums the rewards of whole episodes: the env as it is."""
        return env

    def build(self, cfg: TrainConfig, vec_env: VecEnv) -> SearchModel:
        return build(cfg, vec_env, self.strategy(cfg))

    def load(
        self, path: Path, vec_env: VecEnv | None = None, cfg: TrainConfig | None = None
    ) -> SearchModel:
        return load(Path(path), vec_env, cfg, None if cfg is None else self.strategy(cfg))

    def train_epoch(
        self,
        model: SearchModel,
        vec_env: VecEnv,
        cfg: TrainConfig,
        epoch: int,  # noqa: ARG002
    ) -> Row | None:
        """Epoch ``epoch`` (1-based, :func:`run_epoch`), stoppable by a signal."""
        return run_epoch(model, cfg, epoch, STOP.requested)

    def evaluate(self, model: SearchModel, vec_env: VecEnv, cfg: TrainConfig) -> dict[str, float]:
        return evaluate_model(model, vec_env, cfg)

    def finalize(self, model: SearchModel) -> None:
        """Load the reported parameters into the policy (what ``model.zip`` keeps)."""
        model.weights = reported_weights(model).clone()
        model.policy.load_from_vector(model.weights.cpu())

    def save(self, model: SearchModel, path: Path) -> None:
        model.save(path)

"""Parameter-space search: Augmented Random Search (sb3-contrib's ``ARS``), rollouts batched.

Why: an episode's outcome (over the rim, or into the socket wall) flips at a threshold of the
controller's gains; white per-step action noise almost never flips it, while a perturbation of
the whole controller held for a whole episode does (docs/learning.md). ARS explores exactly so:
every update draws ``n_delta`` directions ``δ_j ~ N(0, I)`` in parameter space, runs the
deterministic policy at ``w + ν δ_j`` and ``w − ν δ_j`` (antithetic, from the same start states),
keeps the ``n_top`` directions with the best ``max(r⁺_j, r⁻_j)`` and steps

    w ← w + α / (n_top σ_R) Σ_top (r⁺_j − r⁻_j) δ_j                  (docs/learning.md, ARS)

with ``σ_R`` the std of the kept returns (Mania et al. 2018, V1; with observation statistics V2).

What this module adds to sb3-contrib's :class:`~sb3_contrib.ARS` (whose update rule, schedules,
seeding and save/load it keeps): :meth:`BatchedARS.evaluate_candidates` runs the episodes of all
``2 n_delta`` candidates of one update in lockstep, one environment each (times
``episodes_per_direction``), with one batched call of :class:`~cnfctl.learners.population.
PopulationMean` per env step for all of them; the + and − candidate of a direction start from the
same seeded state. The budget counts every env step of those rollouts.

One epoch (``train.episodes_per_epoch`` episodes) is ``episodes_per_epoch / (2 n_delta E)``
updates (``E = algo.episodes_per_direction``), so the budget ``epochs × episodes_per_epoch ×
horizon`` is the same for PPO and ARS. Selection (``algo.select``): ``last`` reports the final
parameters. ``best``: the search point is kept every ``algo.snapshot_every`` epochs; the last
``algo.select_epochs`` epochs of the budget do no update but each evaluates one of the latest
snapshots on the epoch's episodes from validation starts (the same for every snapshot, disjoint
from the evaluation starts and Table I's); the run reports the snapshot with the best validation
success (then return). Those episodes are part of the budget.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from sb3_contrib import ARS
from stable_baselines3.common.utils import LinearSchedule

from cnfctl.config import load_defaults
from cnfctl.errors import is_int, is_number, require
from cnfctl.learners.epochs import epoch_seed
from cnfctl.learners.policies import MeanPolicy, custom_objects
from cnfctl.learners.population import PopulationMean
from cnfctl.learners.stop import STOP
from cnfctl.learners.strata import centered_ranks, stratified_seeds, validation_seeds

#: ``algo.starts`` values: each direction's + and − candidate from one start state of its own
#: (``paired``; ``stratified``: those starts cover the cells of the start square,
#: :mod:`cnfctl.learners.strata`), or every candidate of an update from the same start states
#: (``shared``).
STARTS = ("paired", "shared", "stratified")
#: ``algo.validation_starts``: ``VALIDATION_SEED + j``, or stratified over the start square.
VALIDATION_STARTS = ("uniform", "stratified")
#: ``algo.fitness``: the update (L1) on the candidates' returns, or on their centered ranks.
FITNESS = ("returns", "rank")
#: ``algo.select`` values: report the final parameters, or the best on validation starts.
SELECTIONS = ("last", "best")
#: Validation episode j of a run starts from ``reset(seed=VALIDATION_SEED + j)``: disjoint from the
#: training seeds (SeedSequence hashes), the evaluation starts (``train.eval_seed`` + j, 10^6 by
#: default) and Table I's (``eval_offsets.seed`` + j).
VALIDATION_SEED = 2_000_000


class Stopped(Exception):
    """A stop was requested during a rollout (the update in progress is discarded)."""


# ----------------------------------------------------------------------------- config


def episodes_per_update(cfg: dict[str, Any]) -> int:
    """``2 n_delta × episodes_per_direction``: the episodes of one ARS update."""
    a = cfg["algo"]
    return 2 * int(a["n_delta"]) * int(a["episodes_per_direction"])


def updates_per_epoch(cfg: dict[str, Any]) -> int:
    """ARS updates in one training epoch of ``train.episodes_per_epoch`` episodes."""
    return int(cfg["train"]["episodes_per_epoch"]) // episodes_per_update(cfg)


def validation_epochs(cfg: dict[str, Any]) -> int:
    """The last epochs that validate snapshots (``algo.select_epochs`` with ``select=best``)."""
    a = cfg["algo"]
    return int(a["select_epochs"]) if a["select"] == "best" else 0


def check_own_keys(cfg: dict[str, Any]) -> None:
    """The ``algo`` keys must be those of conf/algo/<algo.name>.yaml (parameter-space search)."""
    name = cfg["algo"]["name"]
    foreign = sorted(set(cfg["algo"]) - set(load_defaults(f"algo/{name}")["algo"]))
    require(
        not foreign,
        f"algo.{foreign[0] if foreign else ''} is not a setting of algo={name} (set by "
        "exploration=gains? it shapes PPO's action noise; parameter-space search explores in "
        "parameter space: use exploration=white)",
    )


def validate(cfg: dict[str, Any]) -> None:
    """Check ``algo.*`` of an ARS config (one-line :class:`ConfigError` at the first problem)."""
    check_own_keys(cfg)
    a = cfg["algo"]
    require(
        is_int(a["n_top"]) and a["n_top"] > 0,
        f"algo.n_top={a['n_top']!r} must be a positive integer",
    )
    require(
        not is_int(a["n_delta"]) or a["n_top"] <= a["n_delta"],
        f"algo.n_top={a['n_top']} must not exceed algo.n_delta={a['n_delta']}",
    )
    require(
        is_number(a["learning_rate"]) and a["learning_rate"] > 0,
        f"algo.learning_rate={a['learning_rate']!r} must be > 0",
    )
    for key, of in (("lr_final", "learning_rate"), ("delta_std_final", "delta_std")):
        require(
            is_number(a[key]) and 0 < a[key] <= 1,
            f"algo.{key}={a[key]!r} must be a fraction in (0, 1] of algo.{of} (1 = constant)",
        )
    warm = a["warm_start_epochs"]
    require(
        is_int(warm) and warm >= 0,
        f"algo.warm_start_epochs={warm!r} must be an integer >= 0",
    )
    require(
        warm == 0 or (cfg["policy"]["kind"] != "mlp" and cfg["flow"]["axis_scale"]),
        f"algo.warm_start_epochs={warm} searches the flow's per-axis scale first: it needs a CNF "
        "policy with flow.axis_scale=true",
    )
    require(
        a["fitness"] in FITNESS,
        f"algo.fitness={a['fitness']!r} is unknown (choose from: {', '.join(FITNESS)})",
    )
    validate_search(cfg)


def validate_search(cfg: dict[str, Any]) -> None:
    """The keys parameter-space searches share (ARS, CMA-ES): population, starts, selection,
    what is searched, observation statistics, and whole updates per epoch."""
    a = cfg["algo"]
    for key in ("n_delta", "episodes_per_direction"):
        require(is_int(a[key]) and a[key] > 0, f"algo.{key}={a[key]!r} must be a positive integer")
    require(
        is_number(a["delta_std"]) and a["delta_std"] > 0,
        f"algo.delta_std={a['delta_std']!r} must be > 0",
    )
    require(
        a["starts"] in STARTS,
        f"algo.starts={a['starts']!r} is unknown (choose from: {', '.join(STARTS)})",
    )
    require(
        a["validation_starts"] in VALIDATION_STARTS,
        f"algo.validation_starts={a['validation_starts']!r} is unknown (choose from: "
        f"{', '.join(VALIDATION_STARTS)})",
    )
    require(
        a["select"] in SELECTIONS,
        f"algo.select={a['select']!r} is unknown (choose from: {', '.join(SELECTIONS)})",
    )
    for key in ("select_epochs", "snapshot_every"):
        require(is_int(a[key]) and a[key] > 0, f"algo.{key}={a[key]!r} must be a positive integer")
    epochs, n_val = int(cfg["train"]["epochs"]), validation_epochs(cfg)
    require(
        n_val == 0 or n_val * int(a["snapshot_every"]) <= epochs - n_val,
        f"algo.select_epochs={a['select_epochs']} snapshots every algo.snapshot_every="
        f"{a['snapshot_every']} epochs do not fit in the {epochs - n_val} training epochs of "
        f"train.epochs={epochs}",
    )
    from cnfctl.learners.policies import SEARCHES

    require(
        a["search"] in SEARCHES,
        f"algo.search={a['search']!r} is unknown (choose from: {', '.join(SEARCHES)})",
    )
    require(
        a["search"] == "all" or cfg["policy"]["kind"] != "mlp",
        "algo.search=heads needs a CNF policy (the heads are the flow's output layers)",
    )
    require(
        isinstance(a["normalize_observations"], bool),
        f"algo.normalize_observations={a['normalize_observations']!r} must be true/false",
    )
    require(
        not a["normalize_observations"] or cfg["policy"]["kind"] == "mlp",
        "algo.normalize_observations=true needs policy=nn: the CNF controllers act on the "
        "physical positions and velocities",
    )
    per_epoch, per_update = int(cfg["train"]["episodes_per_epoch"]), episodes_per_update(cfg)
    require(
        per_epoch % per_update == 0,
        f"algo.n_delta={a['n_delta']} x algo.episodes_per_direction={a['episodes_per_direction']}"
        f" gives {per_update} episodes per update (+ and - of each direction), which must divide "
        f"train.episodes_per_epoch={per_epoch} (every epoch holds whole updates)",
    )


def n_envs(cfg: dict[str, Any]) -> int:
    """Environments an ARS run steps in lockstep: one per episode of an update (and at least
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
    it returns True, :class:`Stopped` is raised.
    """
    n = len(seeds)
    obs = np.stack([envs[i].reset(seed=int(s))[0] for i, s in enumerate(seeds)]).astype(np.float64)
    active = np.ones(n, dtype=bool)
    ret = np.zeros(n)
    terms: list[dict[str, float]] = [{} for _ in range(n)]
    episodes: list[dict[str, float] | None] = [None] * n
    obs_sum, obs_sumsq, steps = obs.sum(0), np.square(obs).sum(0), 0
    while active.any():
        if stop is not None and stop():
            raise Stopped
        actions = act(obs)
        for i in np.flatnonzero(active):
            o, r, terminated, truncated, info = envs[i].step(actions[i])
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


# ----------------------------------------------------------------------------- the algorithm


class BatchedARS(ARS):
    """sb3-contrib's ARS whose candidates' episodes run in lockstep (see the module doc).

    ``self.env`` is a VecEnv whose ``envs`` are stepped directly, one candidate episode each.
    ``run_seed`` seeds the start states: direction j's episode e of update u starts from
    ``epoch_seed(run_seed, j E + e, u)`` for both its + and − candidate.
    """

    run_seed: int = 0
    #: updates at the start that perturb only the flow's per-axis scale (``warm_start_epochs``)
    warm_updates: int = 0

    def _do_one_update(self, callback: Any, async_eval: Any) -> None:
        """sb3-contrib's update; during the first :attr:`warm_updates` updates the same rule
        (L1, docs/learning.md) with the directions restricted to the per-axis scale: the
        couplings start from a learned diagonal (the same random draws as sb3-contrib's)."""
        if self._n_updates >= self.warm_updates:
            return super()._do_one_update(callback, async_eval)
        std = self.delta_std_schedule(self._current_progress_remaining)
        lr = self.lr_schedule(self._current_progress_remaining)
        deltas = torch.normal(mean=0.0, std=1.0, size=(self.n_delta, self.n_params))
        deltas = deltas * self._axis_mask()
        candidates = torch.cat([self.weights + std * deltas, self.weights - std * deltas])
        with torch.no_grad():
            returns = self.evaluate_candidates(candidates, callback, async_eval)
        plus, minus = returns[: self.n_delta], returns[self.n_delta :]
        top = torch.argsort(torch.maximum(plus, minus), descending=True)[: self.n_top]
        spread = torch.cat([plus[top], minus[top]]).std()
        step = lr / (self.n_top * spread + 1e-6)
        self.weights = self.weights + step * ((plus[top] - minus[top]) @ deltas[top])
        self.policy.load_from_vector(self.weights.cpu())
        self.logger.record("train/delta_std", std)
        self.logger.record("train/learning_rate", lr)
        self.logger.record("train/step_size", float(step))
        self.logger.record("rollout/return_std", float(spread))
        self._n_updates += 1

    def _axis_mask(self) -> torch.Tensor:
        """1 on the per-axis scale's entries of the parameter vector, 0 elsewhere."""
        mask = [
            torch.full((p.numel(),), float(name.endswith("raw")))
            for name, p in zip(self.policy.searched(), self.policy.parameters(), strict=True)
        ]
        return torch.cat(mask)

    def _setup_model(self) -> None:
        if not list(
            self.policy_class(
                self.observation_space, self.action_space, **self.policy_kwargs
            ).parameters()
        ):
            self._setup_without_parameters()
        else:
            super()._setup_model()
        self.population = PopulationMean(self.policy.mean, self.policy.searched())
        self.last_episodes: list[dict[str, float]] = []
        self.stop: Any = None

    def _setup_without_parameters(self) -> None:
        """A policy with nothing to search (``flow.layers=0`` without the axis scale: linear
        consensus): every update evaluates the same controller and leaves it as it is."""
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(
            self.observation_space, self.action_space, **self.policy_kwargs
        ).to(self.device)
        self.weights = torch.zeros(0)
        self.n_params = 0

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "population", "last_episodes", "stop"]

    def set_parameters(
        self, load_path_or_dict: Any, exact_match: bool = True, device: Any = "auto"
    ) -> None:
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)
        # sb3-contrib sets its search point from the policy before the saved values are loaded
        params = list(self.policy.parameters())
        if params:
            self.weights = torch.nn.utils.parameters_to_vector(params).detach()

    def act(self, weights: np.ndarray, per: int) -> Any:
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

    def start_seeds(self, update: int) -> list[int]:
        """Reset seeds of the ``2 n_delta × E`` candidate episodes of update ``update`` (1-based):
        candidate p (p < n_delta: +δ_p, else −δ_{p − n_delta}), episode e; with
        ``starts="shared"`` every candidate gets the same E starts; ``"stratified"``: as paired,
        the ``n_delta × E`` starts stratified over the start square."""
        E = self.n_eval_episodes
        starts = getattr(self, "starts", "paired")
        if starts == "stratified":
            own = stratified_seeds([self.run_seed, update], self.n_delta * E)
            return [own[(p % self.n_delta) * E + e] for p in range(self.pop_size) for e in range(E)]
        shared = starts == "shared"
        return [
            epoch_seed(self.run_seed, e if shared else (p % self.n_delta) * E + e, update)
            for p in range(self.pop_size)
            for e in range(E)
        ]

    def evaluate_candidates(
        self, candidate_weights: torch.Tensor, callback: Any, async_eval: Any
    ) -> torch.Tensor:  # noqa: ARG002
        E = self.n_eval_episodes
        weights = candidate_weights.detach().double().numpy()
        out = rollout(
            self.env.envs, self.act(weights, E), self.start_seeds(self._n_updates + 1), self.stop
        )
        self.num_timesteps += out.steps
        self.last_episodes.extend(out.episodes)
        if self.policy.normalize_observations:
            self._update_obs_stats(out)
        returns = out.returns.reshape(self.pop_size, E).sum(1)
        if not np.isfinite(returns).all():  # blown-up episodes end finite: this is a bug
            raise FloatingPointError("a candidate's return is not finite; no update is made")
        if getattr(self, "fitness", "returns") == "rank":
            returns = centered_ranks(returns)
        return torch.as_tensor(returns, dtype=candidate_weights.dtype)

    def _update_obs_stats(self, out: Rollout) -> None:
        """Merge the rollout's observation moments into the policy's running statistics."""
        pol = self.policy
        n_new = out.steps + len(out.returns)
        mean_new = out.obs_sum / n_new
        var_new = out.obs_sumsq / n_new - mean_new**2
        n_old = float(pol.obs_count)
        mean_old, var_old = pol.obs_mean.double().numpy(), pol.obs_var.double().numpy()
        if n_old == 0:
            var_old = np.zeros_like(var_old)
        total = n_old + n_new
        delta = mean_new - mean_old
        mean = mean_old + delta * n_new / total
        var = (var_old * n_old + var_new * n_new + delta**2 * n_old * n_new / total) / total
        with torch.no_grad():
            pol.obs_mean.copy_(torch.as_tensor(mean))
            pol.obs_var.copy_(torch.as_tensor(np.maximum(var, 1e-8)))
            pol.obs_count.fill_(total)


def build_model(cfg: dict[str, Any], vec_env: Any) -> BatchedARS:
    """A fresh :class:`BatchedARS` with the run's policy, seeded (``seed``)."""
    a = cfg["algo"]
    lr, std = float(a["learning_rate"]), float(a["delta_std"])
    model = BatchedARS(
        MeanPolicy,
        vec_env,
        n_delta=int(a["n_delta"]),
        n_top=int(a["n_top"]),
        learning_rate=_schedule(lr, float(a["lr_final"])),
        delta_std=_schedule(std, float(a["delta_std_final"])),
        zero_policy=False,  # the CNF policies start at their identity flow, linear consensus
        n_eval_episodes=int(a["episodes_per_direction"]),
        policy_kwargs=policy_kwargs(cfg),
        seed=int(cfg["seed"]),
        device="cpu",
        verbose=0,
    )
    model.run_seed = int(cfg["seed"])
    model.starts, model.fitness = str(a["starts"]), str(a["fitness"])
    model.warm_updates = int(a["warm_start_epochs"]) * updates_per_epoch(cfg)
    silence(model)
    return model


def _schedule(value: float, final: float) -> Any:
    """``value`` constant (``final`` = 1), or linear from ``value`` to ``final × value`` over the
    budget (sb3's progress runs from 1 to 0 with the env steps)."""
    return value if final == 1 else LinearSchedule(value, value * final, 1.0)


def load_model(path: Any, vec_env: Any = None, cfg: dict[str, Any] | None = None) -> BatchedARS:
    """A saved :class:`BatchedARS` (``model.zip``, also of an older cnfctl) on the CPU, with
    ``vec_env``; ``cfg`` gives the seed and the starts of further updates."""
    return load_with(BatchedARS, path, vec_env, cfg)


def load_with(cls: type, path: Any, vec_env: Any, cfg: dict[str, Any] | None) -> Any:
    """``cls.load`` (BatchedARS or a subclass) with the run's seed and starts set."""
    model = cls.load(path, env=vec_env, device="cpu", custom_objects=custom_objects(path))
    model.run_seed = int(cfg["seed"]) if cfg is not None else 0
    model.starts = str(cfg["algo"]["starts"]) if cfg is not None else "paired"
    if cfg is not None and "fitness" in cfg["algo"]:
        model.fitness = str(cfg["algo"]["fitness"])
    if cfg is not None and "warm_start_epochs" in cfg["algo"]:
        model.warm_updates = int(cfg["algo"]["warm_start_epochs"]) * updates_per_epoch(cfg)
    silence(model)
    return model


def silence(model: Any) -> None:
    """No SB3 logger output (the epoch rows read its recorded values)."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))


def policy_kwargs(cfg: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments of :class:`~cnfctl.learners.policies.MeanPolicy` from ``policy.*``,
    ``flow.*``, ``controller.*`` and ``algo.normalize_observations``."""
    kind, a = cfg["policy"]["kind"], cfg["algo"]
    base = {
        "kind": kind,
        "normalize_observations": bool(a["normalize_observations"]),
        "search": str(a["search"]),
    }
    if kind == "mlp":
        return {
            **base,
            "net_arch": [int(w) for w in cfg["policy"]["net_arch"]],
            "activation": str(cfg["policy"]["activation"]),
        }
    flow, ctrl = cfg["flow"], cfg["controller"]
    return {
        **base,
        "flow_layers": int(flow["layers"]),
        "flow_hidden": int(flow["hidden"]),
        "flow_init": str(flow["init"]),
        "scale_bound": float(flow["scale_bound"]),
        "flow_axis_scale": bool(flow["axis_scale"]),
        "flow_length_scale": float(flow["length_scale"]),
        "stiffness": float(ctrl["stiffness"]),
        "damping": float(ctrl["damping"]),
        "damping_kind": str(ctrl["damping_kind"]),
        "saturation": None if ctrl["saturation"] is None else float(ctrl["saturation"]),
    }


# ----------------------------------------------------------------------------- epochs


def evaluate(
    model: BatchedARS, envs: list[Any], episodes: int, seed0: int, weights: Any = None
) -> Rollout:
    """Deterministic episodes of the parameters ``weights`` (default: the current search point)
    from ``reset(seed=seed0 + j)``, all in lockstep."""
    w = (model.weights if weights is None else weights).detach().double().numpy()[None]
    return rollout(envs[:episodes], model.act(w, episodes), [seed0 + j for j in range(episodes)])


def run_epoch(
    model: BatchedARS, cfg: dict[str, Any], epoch: int, stop: Any
) -> dict[str, Any] | None:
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


def _keep_snapshot(model: BatchedARS, cfg: dict[str, Any], epoch: int) -> None:
    """``select=best``: keep the search point every ``snapshot_every`` epochs (the latest
    ``select_epochs`` of them)."""
    n = validation_epochs(cfg)
    if n == 0 or epoch % int(cfg["algo"]["snapshot_every"]):
        return
    selection = getattr(model, "selection", None) or {}
    snapshots = [*selection.get("snapshots", []), (epoch, model.weights.clone())][-n:]
    model.selection = {**selection, "snapshots": snapshots}


def _validation_epoch(model: BatchedARS, cfg: dict[str, Any], epoch: int) -> dict[str, Any]:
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


def reported_weights(model: BatchedARS) -> torch.Tensor:
    """The parameters a run reports: with ``select=best`` the best validated snapshot once one
    is validated, else the search point."""
    best = (getattr(model, "selection", None) or {}).get("best")
    return model.weights if best is None else best["weights"]


def _epoch_row(model: BatchedARS, epoch: int, episodes: list[dict[str, float]]) -> dict[str, Any]:
    row: dict[str, Any] = {"epoch": epoch}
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


def wrap_env(cfg: dict[str, Any], env: Any) -> Any:  # noqa: ARG001
    """ARS sums the rewards of whole episodes: the env as it is."""
    return env


def train_epoch(
    model: BatchedARS, vec_env: Any, cfg: dict[str, Any], epoch: int
) -> dict[str, Any] | None:  # noqa: ARG001
    """Epoch ``epoch`` (1-based) of an ARS run (:func:`run_epoch`), stoppable by a signal."""
    return run_epoch(model, cfg, epoch, STOP.requested)


def evaluate_model(model: BatchedARS, vec_env: Any, cfg: dict[str, Any]) -> dict[str, float]:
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


def finalize(model: BatchedARS) -> None:
    """Load the reported parameters into the policy (what ``model.zip`` keeps)."""
    model.weights = reported_weights(model).clone()
    model.policy.load_from_vector(model.weights.cpu())

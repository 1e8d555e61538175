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
parameters; ``best`` evaluates the mean parameters on ``algo.validation_episodes`` validation
starts (seeds disjoint from the evaluation starts and Table I's) at the end of every epoch,
counts those episodes in the budget, and reports the best parameters seen so far.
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

#: ``algo.starts`` values: each direction's + and − candidate from one start state of its own
#: (``paired``), or every candidate of an update from the same start states (``shared``).
STARTS = ("paired", "shared")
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


def validation_episodes(cfg: dict[str, Any]) -> int:
    """Validation episodes per epoch: ``algo.validation_episodes`` with ``algo.select=best``."""
    a = cfg["algo"]
    return int(a["validation_episodes"]) if a["select"] == "best" else 0


def updates_per_epoch(cfg: dict[str, Any]) -> int:
    """ARS updates in one epoch of ``train.episodes_per_epoch`` episodes (the validation
    episodes of ``algo.select=best`` are part of the epoch)."""
    per_epoch = int(cfg["train"]["episodes_per_epoch"]) - validation_episodes(cfg)
    return per_epoch // episodes_per_update(cfg)


def _own_keys() -> set[str]:
    """The keys of ``algo`` in conf/algo/ars.yaml (the only keys an ARS config may have)."""
    return set(load_defaults("algo/ars")["algo"])


def validate(cfg: dict[str, Any]) -> None:
    """Check ``algo.*`` of an ARS config (one-line :class:`ConfigError` at the first problem)."""
    a = cfg["algo"]
    foreign = sorted(set(a) - _own_keys())
    require(
        not foreign,
        f"algo.{foreign[0] if foreign else ''} is not a setting of algo=ars (set by "
        "exploration=gains? it shapes PPO's action noise; ARS explores in parameter space: "
        "use exploration=white)",
    )
    for key in ("n_delta", "n_top", "episodes_per_direction"):
        require(is_int(a[key]) and a[key] > 0, f"algo.{key}={a[key]!r} must be a positive integer")
    require(
        a["n_top"] <= a["n_delta"],
        f"algo.n_top={a['n_top']} must not exceed algo.n_delta={a['n_delta']}",
    )
    for key in ("delta_std", "learning_rate"):
        require(is_number(a[key]) and a[key] > 0, f"algo.{key}={a[key]!r} must be > 0")
    for key, of in (("lr_final", "learning_rate"), ("delta_std_final", "delta_std")):
        require(
            is_number(a[key]) and 0 < a[key] <= 1,
            f"algo.{key}={a[key]!r} must be a fraction in (0, 1] of algo.{of} (1 = constant)",
        )
    require(
        a["starts"] in STARTS,
        f"algo.starts={a['starts']!r} is unknown (choose from: {', '.join(STARTS)})",
    )
    require(
        a["select"] in SELECTIONS,
        f"algo.select={a['select']!r} is unknown (choose from: {', '.join(SELECTIONS)})",
    )
    require(
        is_int(a["validation_episodes"]) and a["validation_episodes"] > 0,
        f"algo.validation_episodes={a['validation_episodes']!r} must be a positive integer",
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
    val = validation_episodes(cfg)
    require(
        per_epoch > val and (per_epoch - val) % per_update == 0,
        f"algo.n_delta={a['n_delta']} x algo.episodes_per_direction={a['episodes_per_direction']}"
        f" gives {per_update} episodes per update (+ and - of each direction), which must divide "
        f"train.episodes_per_epoch={per_epoch}"
        + (f" minus the {val} validation episodes" if val else "")
        + " (every epoch holds whole updates)",
    )


def n_envs(cfg: dict[str, Any]) -> int:
    """Environments an ARS run steps in lockstep: one per episode of an update (and at least
    ``train.eval_episodes`` for the evaluation)."""
    return max(
        episodes_per_update(cfg), int(cfg["train"]["eval_episodes"]), validation_episodes(cfg)
    )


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
        ``starts="shared"`` every candidate gets the same E starts."""
        E = self.n_eval_episodes
        shared = getattr(self, "starts", "paired") == "shared"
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
    model.starts = str(a["starts"])
    _silence(model)
    return model


def _schedule(value: float, final: float) -> Any:
    """``value`` constant (``final`` = 1), or linear from ``value`` to ``final × value`` over the
    budget (sb3's progress runs from 1 to 0 with the env steps)."""
    return value if final == 1 else LinearSchedule(value, value * final, 1.0)


def load_model(path: Any, vec_env: Any = None, cfg: dict[str, Any] | None = None) -> BatchedARS:
    """A saved :class:`BatchedARS` (``model.zip``, also of an older cnfctl) on the CPU, with
    ``vec_env``; ``cfg`` gives the seed and the starts of further updates."""
    model = BatchedARS.load(path, env=vec_env, device="cpu", custom_objects=custom_objects(path))
    model.run_seed = int(cfg["seed"]) if cfg is not None else 0
    model.starts = str(cfg["algo"]["starts"]) if cfg is not None else "paired"
    _silence(model)
    return model


def _silence(model: Any) -> None:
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
    snapshot = (
        model.weights.clone(),
        {k: v.clone() for k, v in model.policy.state_dict().items()},
        model.num_timesteps,
        model._n_updates,
        getattr(model, "best", None),
    )
    model.last_episodes = []
    model.stop = stop
    steps0 = model.num_timesteps
    t0 = time.perf_counter()
    try:
        for _ in range(per_epoch_updates):
            model._update_current_progress_remaining(model.num_timesteps, budget)
            model._do_one_update(None, None)
        rollout_s = time.perf_counter() - t0
        row = _epoch_row(model, epoch, model.last_episodes)
        if cfg["algo"]["select"] == "best":
            _validate_and_keep_best(model, cfg, row)
    except Stopped:
        weights, state, steps, updates, best = snapshot
        model.weights = weights
        model.policy.load_state_dict(state)
        model.num_timesteps, model._n_updates = steps, updates
        model.best = best
        return None
    finally:
        model.stop = None
    elapsed = time.perf_counter() - t0
    row["env_steps"] = model.num_timesteps
    row["env_steps_per_s"] = (model.num_timesteps - steps0) / elapsed if elapsed > 0 else math.nan
    row["rollout_s"] = rollout_s
    row["update_s"] = elapsed - rollout_s
    return row


def _validate_and_keep_best(model: BatchedARS, cfg: dict[str, Any], row: dict[str, Any]) -> None:
    """``algo.select=best``: evaluate the current parameters on the validation starts (counted in
    the budget) and remember them if they are the best so far (success, then return)."""
    n = int(cfg["algo"]["validation_episodes"])
    out = rollout(
        model.env.envs[:n],
        model.act(model.weights.double().numpy()[None], n),
        [VALIDATION_SEED + j for j in range(n)],
        model.stop,
    )
    model.num_timesteps += out.steps
    success = float(np.mean([e["success"] for e in out.episodes]))
    score = (success, float(np.mean(out.returns)))
    row["validation_success_rate"], row["validation_return"] = score
    best = getattr(model, "best", None)
    if best is None or score > tuple(best["score"]):
        model.best = {"score": list(score), "weights": model.weights.clone(), "epoch": row["epoch"]}
    row["best_epoch"] = model.best["epoch"]


def reported_weights(model: BatchedARS) -> torch.Tensor:
    """The parameters a finished run reports: the best on validation (``algo.select=best``),
    else the search point."""
    best = getattr(model, "best", None)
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

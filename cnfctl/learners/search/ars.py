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
``episodes_per_direction``), with one batched call of :class:`~cnfctl.learners.search.population.
PopulationMean` per env step for all of them; the + and − candidate of a direction start from the
same seeded state. The budget counts every env step of those rollouts.

Epochs, selection (``algo.select``) and the evaluation ARS shares with CMA-ES:
:mod:`cnfctl.learners.search.loop`. The check of ``algo.*`` (before torch is imported):
:mod:`cnfctl.learners.search.ars_config`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from sb3_contrib import ARS
from stable_baselines3.common.utils import LinearSchedule

from cnfctl import trust
from cnfctl.core.axis_scale import is_axis_scale
from cnfctl.learners import safe_load
from cnfctl.learners.base import Config, silence
from cnfctl.learners.compat import custom_objects
from cnfctl.learners.epochs import epoch_seed
from cnfctl.learners.policies.means import CNFSpec, MeanPolicy
from cnfctl.learners.search import ars_config
from cnfctl.learners.search.config import updates_per_epoch
from cnfctl.learners.search.loop import (
    Rollout,
    SearchLearner,
    decode_selection,
    encode_selection,
    rollout,
)
from cnfctl.learners.search.population import PopulationMean
from cnfctl.learners.search.strata import centered_ranks, stratified_seeds

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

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
            torch.full((p.numel(),), float(is_axis_scale(name)))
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
        # the selection is saved as JSON (selection_state): read without unpickling
        return [
            *super()._excluded_save_params(),
            "population",
            "last_episodes",
            "stop",
            "selection",
        ]

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        self.selection_state = encode_selection(getattr(self, "selection", None))
        super().save(path, exclude=exclude, include=include)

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


def build_model(cfg: dict[str, Any], vec_env: VecEnv) -> BatchedARS:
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


def load_model(
    path: Any, vec_env: VecEnv | None = None, cfg: dict[str, Any] | None = None
) -> BatchedARS:
    """A saved :class:`BatchedARS` (``model.zip``, also of an older cnfctl) on the CPU, with
    ``vec_env``, rebuilt from the run's config ``cfg`` and the zip's tensors
    (:func:`load_safe`); with ``trust=true`` SB3's own load (:func:`load_with`)."""
    if trust.trusted():
        return load_with(BatchedARS, path, vec_env, cfg)
    return load_safe(build_model, Path(path), vec_env, cfg)[0]


def load_safe(
    build: Any, path: Path, vec_env: VecEnv | None, cfg: dict[str, Any] | None
) -> tuple[Any, torch.Tensor, safe_load.Saved]:
    """``(model, start, saved)``: the model ``build(cfg, env)`` makes, with the tensors,
    counters and selection of ``path`` put back, nothing unpickled (:mod:`cnfctl.learners.
    safe_load`); ``start`` is the search point it was built with (the run's first)."""
    cfg = safe_load.config_of(path, cfg)
    saved = safe_load.read(path)
    model = build(cfg, vec_env if vec_env is not None else safe_load.spaces_env(cfg))
    start = model.weights.clone()
    safe_load.restore(model, saved)
    if saved.data.get("selection_state") is not None:
        model.selection = decode_selection(saved.data["selection_state"])
    return model, start, saved


def load_with(cls: type, path: Any, vec_env: VecEnv, cfg: dict[str, Any] | None) -> Any:
    """``cls.load`` (BatchedARS or a subclass), which unpickles (``trust=true``), with the
    run's seed and starts set."""
    model = cls.load(path, env=vec_env, device="cpu", custom_objects=custom_objects(path))
    if model.__dict__.get("selection_state") is not None:
        model.selection = decode_selection(model.selection_state)
    model.run_seed = int(cfg["seed"]) if cfg is not None else 0
    model.starts = str(cfg["algo"]["starts"]) if cfg is not None else "paired"
    if cfg is not None and "fitness" in cfg["algo"]:
        model.fitness = str(cfg["algo"]["fitness"])
    if cfg is not None and "warm_start_epochs" in cfg["algo"]:
        model.warm_updates = int(cfg["algo"]["warm_start_epochs"]) * updates_per_epoch(cfg)
    silence(model)
    return model


def policy_kwargs(cfg: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments of :class:`~cnfctl.learners.policies.means.MeanPolicy` from ``policy.*``,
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
    return {**base, **CNFSpec.from_config(cfg).kwargs()}


class ARSLearner(SearchLearner):
    """The :class:`~cnfctl.learners.base.Learner` of ``algo=ars`` (the module doc)."""

    name = "ars"

    def validate(self, cfg: Config) -> None:
        ars_config.validate(cfg)

    def build(self, cfg: Config, vec_env: VecEnv) -> BatchedARS:
        return build_model(cfg, vec_env)

    def load(
        self, path: Path, vec_env: VecEnv | None = None, cfg: Config | None = None
    ) -> BatchedARS:
        return load_model(path, vec_env, cfg)


LEARNER = ARSLearner()

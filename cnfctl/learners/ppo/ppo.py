"""PPO (stable-baselines3) on the dual-arm task: one epoch = one rollout + update.

One epoch = one PPO rollout + update of ``train.episodes_per_epoch * env.horizon`` env steps,
collected by ``train.n_envs`` environments in lockstep (SB3 ``n_steps`` = that / n_envs). Every
epoch holds whole episodes: the environments are reset at its start with seeds derived from
``(seed * 1000 + i, epoch)`` (env i), so an epoch depends only on the model, the RNG state and its
number — which is what makes a resumed run continue exactly as the uninterrupted one would.

Logged per epoch: ``return_mean``, ``success_rate``, ``final_distance`` and the reward terms over
the epoch's episodes, ``blowups`` (how many ended because their physics blew up, at their last
finite state); PPO's ``policy_loss``, ``value_loss``, ``entropy``, ``approx_kl``,
``clip_fraction``, ``explained_variance``; the learned ``std``; timings. The check of ``algo.*``
and ``train.n_envs`` (before torch is imported): :class:`cnfctl.schema.PPOSettings`.
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cnfctl import trust
from cnfctl.learners import safe_load
from cnfctl.learners.base import Row, silence
from cnfctl.learners.compat import custom_objects
from cnfctl.learners.epochs import epoch_seed, steps_per_epoch
from cnfctl.learners.policies.actor_critic import policy_spec
from cnfctl.learners.stop import STOP
from cnfctl.schema import TrainConfig

if TYPE_CHECKING:  # SB3 is imported where it is used (import time of the CLI)
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.vec_env import VecEnv


def _horizon_terminal_wrapper() -> type:
    import gymnasium as gym

    class HorizonIsTerminal(gym.Wrapper):
        """The end of the fixed horizon is a real end: no value bootstrap."""

        def step(self, action: Any) -> Any:
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, reward, terminated or truncated, False, info

    return HorizonIsTerminal


def ppo_kwargs(cfg: TrainConfig) -> dict[str, Any]:
    """Keyword arguments of ``PPO(...)`` from ``algo.*`` and the epoch size."""
    a = cfg.algo
    return {
        "learning_rate": float(a.learning_rate),
        "n_steps": steps_per_epoch(cfg) // cfg.train.n_envs,
        "batch_size": a.batch_size,
        "n_epochs": a.n_epochs,
        "gamma": float(a.gamma),
        "gae_lambda": float(a.gae_lambda),
        "clip_range": float(a.clip_range),
        "normalize_advantage": a.normalize_advantage,
        "ent_coef": float(a.ent_coef),
        "vf_coef": float(a.vf_coef),
        "max_grad_norm": float(a.max_grad_norm),
        "use_sde": a.use_sde,
        "sde_sample_freq": a.sde_sample_freq,
        "target_kl": None if a.target_kl is None else float(a.target_kl),
    }


def build_model(cfg: TrainConfig, vec_env: VecEnv) -> PPO:
    """A fresh ``PPO`` with the run's policy
    (:func:`cnfctl.learners.policies.actor_critic.policy_spec`), seeded."""
    from stable_baselines3 import PPO

    policy, policy_kwargs = policy_spec(cfg)
    with warnings.catch_warnings():
        # 5000 steps per epoch / minibatch 128 leaves one short minibatch: intended
        # (docs/learning.md, "PPO").
        warnings.filterwarnings("ignore", message=".*mini-batch.*")
        model = PPO(
            policy,
            vec_env,
            policy_kwargs=policy_kwargs,
            seed=cfg.seed,
            device="cpu",
            verbose=0,
            **ppo_kwargs(cfg),
        )
    silence(model)
    return model


def load_model(path: Path, vec_env: VecEnv | None = None, cfg: TrainConfig | None = None) -> Any:
    """A saved ``PPO`` (``model.zip``, also of an older cnfctl) on the CPU, with ``vec_env``:
    rebuilt from the run's config ``cfg`` and the zip's tensors, nothing unpickled
    (:mod:`cnfctl.learners.safe_load`); with ``trust=true``, SB3's own load."""
    if trust.trusted():
        return load_trusted(path, vec_env)
    cfg = safe_load.config_of(path, cfg)
    saved = safe_load.read(path)
    model = build_model(cfg, vec_env if vec_env is not None else safe_load.spaces_env(cfg))
    return safe_load.restore(model, saved)


def load_trusted(path: Path, vec_env: VecEnv | None = None) -> Any:
    """SB3's ``PPO.load`` of ``path``, which unpickles it (``trust=true``)."""
    from stable_baselines3 import PPO

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*mini-batch.*")
        model = PPO.load(path, env=vec_env, device="cpu", custom_objects=custom_objects(path))
    silence(model)
    return model


def _episode_callback(n_envs: int) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeStats(BaseCallback):
        """Collect finished episodes (return, success, final distance, reward terms) of one rollout;
        stop the rollout when a stop signal arrived."""

        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.episodes: list[dict[str, float]] = []
            self._ret = np.zeros(n_envs)
            self._terms: list[dict[str, float]] = [{} for _ in range(n_envs)]
            self.rollout_s = 0.0
            self._t0 = 0.0

        def _on_rollout_start(self) -> None:
            self._t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout_s = time.perf_counter() - self._t0
            check_finite_rollout(self.model.rollout_buffer)  # before the update uses it

        def _on_step(self) -> bool:
            rewards, dones, infos = (
                self.locals["rewards"],
                self.locals["dones"],
                self.locals["infos"],
            )
            self._ret += rewards
            for i, info in enumerate(infos):
                acc = self._terms[i]
                for k, v in info.get("reward_terms", {}).items():
                    acc[k] = acc.get(k, 0.0) + float(v)
                if dones[i]:
                    ep = {
                        "return": float(self._ret[i]),
                        "success": float(bool(info.get("is_success", False))),
                        "final_distance": float(info.get("distance", math.nan)),
                        "blowup": float(bool(info.get("physics_blowup", False))),
                    }
                    ep.update({f"reward_{k}": v for k, v in acc.items()})
                    self.episodes.append(ep)
                    self._ret[i] = 0.0
                    self._terms[i] = {}
            return not STOP.requested()

    return EpisodeStats()


def check_finite_rollout(buffer: RolloutBuffer) -> None:
    """Refuse to update from a rollout with a non-finite observation, reward, value or return
    (an episode whose physics blew up ends at its last finite state, so this means a bug): the
    run fails instead of training on NaN."""
    for name in ("observations", "rewards", "values", "returns", "advantages", "log_probs"):
        if not np.isfinite(getattr(buffer, name)).all():
            raise FloatingPointError(
                f"the rollout holds a non-finite {name[:-1]}; no update is made from it"
            )


def _reset_for_epoch(model: PPO, vec_env: VecEnv, seed: int, epoch: int) -> None:
    obs = [env.reset(seed=epoch_seed(seed, i, epoch))[0] for i, env in enumerate(vec_env.envs)]
    model._last_obs = np.stack(obs).astype(np.float32)
    model._last_episode_starts = np.ones(vec_env.num_envs, dtype=bool)


def freeze_policy(model: PPO, frozen: bool) -> None:
    """Freeze (or unfreeze) every policy parameter but the value function's (value-only
    updates: ``algo.policy_warmup_epochs``). Frozen parameters get no gradient, so Adam skips
    them and their moment estimates start at the first real update."""
    pol = model.policy
    value = {id(p) for m in (pol.value_net, pol.mlp_extractor.value_net) for p in m.parameters()}
    fixed = {id(p) for p in getattr(pol, "fixed_parameters", list)()}
    for p in pol.parameters():
        if id(p) not in value and id(p) not in fixed:
            p.requires_grad_(not frozen)


def run_epoch(
    model: PPO, vec_env: VecEnv, seed: int, epoch: int, per_epoch: int
) -> dict[str, Any] | None:
    """Epoch ``epoch`` (1-based): seeded reset, one PPO rollout + update; its metrics row.

    Returns None (and leaves the model as it was) if a stop signal cut the rollout short.
    """
    _reset_for_epoch(model, vec_env, seed, epoch)
    cb = _episode_callback(vec_env.num_envs)
    t0 = time.perf_counter()
    model.learn(total_timesteps=per_epoch, callback=cb, reset_num_timesteps=False)
    learn_s = time.perf_counter() - t0
    if model.num_timesteps != epoch * per_epoch:
        model.num_timesteps = (epoch - 1) * per_epoch
        return None
    return _epoch_row(
        model, epoch, epoch * per_epoch, cb.episodes, cb.rollout_s, learn_s, per_epoch
    )


def evaluate(model: PPO, envs: list[Any], episodes: int, seed0: int) -> dict[str, float]:
    """Deterministic (mean-action) episodes from ``reset(seed=seed0 + j)``, batched over ``envs``.

    Returns ``eval_success_rate``, ``eval_return`` and ``eval_final_distance`` (means).
    """
    returns, successes, distances = [], [], []
    n = len(envs)
    for start in range(0, episodes, n):
        active = envs[: min(n, episodes - start)]
        obs = np.stack([e.reset(seed=seed0 + start + j)[0] for j, e in enumerate(active)])
        ret = np.zeros(len(active))
        done = np.zeros(len(active), dtype=bool)
        while not done.all():
            action, _ = model.policy.predict(obs, deterministic=True)
            for j, e in enumerate(active):
                if done[j]:
                    continue
                o, r, terminated, truncated, info = e.step(action[j])
                obs[j] = o
                ret[j] += r
                if terminated or truncated:
                    done[j] = True
                    successes.append(float(bool(info.get("is_success", False))))
                    distances.append(float(info.get("distance", math.nan)))
        returns.extend(ret.tolist())
    return {
        "eval_success_rate": float(np.mean(successes)),
        "eval_return": float(np.mean(returns)),
        "eval_final_distance": float(np.mean(distances)),
    }


def _epoch_row(
    model: PPO,
    epoch: int,
    env_steps: int,
    episodes: list[dict[str, float]],
    rollout_s: float,
    learn_s: float,
    n_steps: int,
) -> dict[str, Any]:
    import torch

    row: dict[str, Any] = {"epoch": epoch, "env_steps": env_steps}
    keys = ["return", "success", "final_distance", "blowup"] + sorted(
        {k for ep in episodes for k in ep if k.startswith("reward_")}
    )
    names = {"return": "return_mean", "success": "success_rate", "blowup": "blowups"}
    for k in keys:
        vals = [ep[k] for ep in episodes if k in ep]
        if k == "blowup":  # how many episodes
            row["blowups"] = int(sum(vals))
        else:
            row[names.get(k, k)] = float(np.mean(vals)) if vals else math.nan
    logged = model.logger.name_to_value
    for ours, sb3 in (
        ("policy_loss", "train/policy_gradient_loss"),
        ("value_loss", "train/value_loss"),
        ("approx_kl", "train/approx_kl"),
        ("clip_fraction", "train/clip_fraction"),
        ("explained_variance", "train/explained_variance"),
    ):
        row[ours] = float(logged.get(sb3, math.nan))
    row["entropy"] = -float(logged.get("train/entropy_loss", math.nan))
    with torch.no_grad():
        row["std"] = float(torch.exp(model.policy.log_std).mean())
    row["episodes"] = len(episodes)
    row["env_steps_per_s"] = n_steps / learn_s if learn_s > 0 else math.nan
    row["rollout_s"] = rollout_s
    row["update_s"] = learn_s - rollout_s
    return row


def n_envs(cfg: TrainConfig) -> int:
    """Environments of a PPO run: ``train.n_envs``."""
    return cfg.train.n_envs


def wrap_env(cfg: TrainConfig, env: Any) -> Any:
    """The training env as PPO sees it (``algo.horizon_is_terminal``: no bootstrap at T)."""
    return _horizon_terminal_wrapper()(env) if cfg.algo.horizon_is_terminal else env


def evaluate_model(model: PPO, vec_env: VecEnv, cfg: TrainConfig) -> dict[str, float]:
    """The deterministic evaluation of the current policy (``train.eval_episodes``)."""
    t = cfg.train
    return evaluate(model, vec_env.envs, t.eval_episodes, t.eval_seed)


def train_epoch(model: PPO, vec_env: VecEnv, cfg: TrainConfig, epoch: int) -> dict[str, Any] | None:
    """Epoch ``epoch`` (1-based) of a PPO run (value-only during ``algo.policy_warmup_epochs``)."""
    freeze_policy(model, epoch <= cfg.algo.policy_warmup_epochs)
    return run_epoch(model, vec_env, cfg.seed, epoch, steps_per_epoch(cfg))


def finalize(model: PPO) -> None:
    """Nothing to do: PPO reports its final policy."""


class PPOLearner:
    """The :class:`~cnfctl.learners.base.Learner` of ``algo=ppo`` (the module doc)."""

    name = "ppo"
    #: nothing of a PPO checkpoint is only pickled: the optimizer state is a state dict
    resume_state: dict[str, str] = {}  # noqa: RUF012 - read only

    def n_envs(self, cfg: TrainConfig) -> int:
        return n_envs(cfg)

    def wrap_env(self, cfg: TrainConfig, env: gym.Env) -> gym.Env:
        return wrap_env(cfg, env)

    def build(self, cfg: TrainConfig, vec_env: VecEnv) -> PPO:
        return build_model(cfg, vec_env)

    def train_epoch(self, model: PPO, vec_env: VecEnv, cfg: TrainConfig, epoch: int) -> Row | None:
        return train_epoch(model, vec_env, cfg, epoch)

    def evaluate(self, model: PPO, vec_env: VecEnv, cfg: TrainConfig) -> dict[str, float]:
        return evaluate_model(model, vec_env, cfg)

    def finalize(self, model: PPO) -> None:
        finalize(model)

    def save(self, model: PPO, path: Path) -> None:
        model.save(path)

    def load(
        self, path: Path, vec_env: VecEnv | None = None, cfg: TrainConfig | None = None
    ) -> PPO:
        return load_model(path, vec_env, cfg)


LEARNER = PPOLearner()

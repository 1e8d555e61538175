"""Every registered learner learns: on a problem whose optimum is known, a few seconds of
training move the policy toward it and improve the objective, the same way for a seed.

The problem (:class:`OneStepConsensus`): two point masses, one step. The observation is the
dual-arm task's ``[p_s, v_s, p_p, v_p]`` with the velocities 0 and an error ``e = p_s - p_p``
drawn per axis; the action ``[f_s, f_p]`` moves each mass by ``g f`` (no inertia), so the error
after the step is ``e' = e + g (f_s - f_p)`` and the reward is ``-|e'|^2 / s^2`` (``s`` = the
error's scale). The policy is CNF-TI with ``flow.layers=0`` and ``flow.axis_scale=true``: linear
consensus with per-axis gains ``K_i = k exp(2 a_i)`` (docs/method.md; cnfctl/core/axis_scale.py),
whose mean gives ``e'_i = (1 - 2 g K_i) e_i``. The optimum is known: ``K_i = 1 / (2 g)``, i.e.
``a_i* = ln(1 / (2 g k)) / 2``, at which every error vanishes in one step. With ``2 g k = 1/4``
the search starts at ``a = 0`` (``e' = 0.75 e``, return about ``-0.56``) and ``a* = ln 2``.

Each test trains through the learner's own :class:`~cnfctl.learners.base.Learner` methods
(``build``, ``train_epoch``, ``evaluate``) on environments of this problem and checks the
deterministic evaluation's return and the distance of the learned log-scales to ``a*``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from cnfctl.config import compose
from cnfctl.envs import factory
from cnfctl.learners import registry
from cnfctl.schema import TrainConfig, parse

#: The error's scale [m] (errors are drawn from U(-S, S) per axis) and the force-to-displacement
#: gain g [m/N] with 2 g k = 1/4 at the default stiffness k = 100 N/m (conf/controller/).
S, G = 0.05, 0.25 / (2 * 100.0)
#: The optimal per-axis log-scale: 2 g k e^{2 a} = 1.
A_STAR = 0.5 * math.log(1.0 / (2 * G * 100.0))


class OneStepConsensus(gym.Env):
    """The one-step problem of the module doc (observation 12, action 6, like the dual-arm env)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (12,), dtype=np.float32)
    action_space = gym.spaces.Box(-100.0, 100.0, (6,), dtype=np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        e = self.np_random.uniform(-S, S, 3)
        self.obs = np.zeros(12, dtype=np.float32)
        self.obs[0:3] = e / 2
        self.obs[6:9] = -e / 2
        return self.obs.copy(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        f = np.asarray(action, dtype=np.float64)
        e = self.obs[0:3].astype(np.float64) - self.obs[6:9] + G * (f[0:3] - f[3:6])
        distance = float(np.linalg.norm(e))
        reward = -float(e @ e) / S**2
        info = {"is_success": distance < 0.1 * S, "distance": distance}
        return self.obs.copy(), reward, True, False, info


#: Per learner: the budget (``train.*``, ``algo.*``) of its learning test, and how many epochs.
BUDGETS = {
    "ppo": (
        [
            "train.n_envs=1",
            "train.episodes_per_epoch=64",
            "algo.batch_size=64",
            "algo.n_epochs=4",
            "algo.learning_rate=2e-2",
            "algo.log_std_init=2.0",
            "algo.normalize_advantage=true",
        ],
        8,
    ),
    "ars": (
        [
            "algo.n_delta=4",
            "algo.n_top=2",
            "algo.episodes_per_direction=4",
            "algo.starts=shared",
            "algo.delta_std=0.1",
            "algo.learning_rate=0.15",
            "train.episodes_per_epoch=32",
        ],
        8,
    ),
    "cma": (["algo.n_delta=4", "algo.delta_std=0.1", "train.episodes_per_epoch=16"], 8),
}


def config(name: str, seed: int = 0, epochs: int | None = None) -> TrainConfig:
    overrides, budget = BUDGETS[name]
    epochs = budget if epochs is None else epochs
    cfg = compose(
        "train",
        [
            f"algo={name}",
            "policy=cnf_ti",
            "flow.layers=0",
            "flow.axis_scale=true",
            "env.horizon=1",
            f"train.epochs={epochs}",
            "train.eval_episodes=32",
            f"seed={seed}",
            *overrides,
        ],
    )
    return parse(cfg)


def log_scales(model: Any) -> np.ndarray:
    """The learned per-axis log-scales ``a`` of the model's policy."""
    policy = model.policy
    flows = [m for m in policy.modules() if hasattr(m, "log_scale") and hasattr(m, "raw")]
    (flow,) = flows
    with torch.no_grad():
        return flow.log_scale.double().numpy().copy()


def learn(name: str, seed: int = 0, epochs: int | None = None) -> dict[str, Any]:
    """Train ``name`` on the one-step problem (its budget, or ``epochs``); the evaluations and
    log-scales before and after."""
    cfg = config(name, seed, epochs)
    learner = registry.get(name)
    torch.set_num_threads(1)
    vec_env = factory.make_vec_env(
        lambda: learner.wrap_env(cfg, OneStepConsensus()), learner.n_envs(cfg)
    )
    try:
        model = learner.build(cfg, vec_env)
        before = learner.evaluate(model, vec_env, cfg)["eval_return"]
        a0 = log_scales(model)
        for epoch in range(1, cfg.train.epochs + 1):
            assert learner.train_epoch(model, vec_env, cfg, epoch) is not None
        learner.finalize(model)
        after = learner.evaluate(model, vec_env, cfg)["eval_return"]
        return {"before": before, "after": after, "a0": a0, "a": log_scales(model)}
    finally:
        vec_env.close()


def test_every_registered_learner_has_a_learning_test() -> None:
    assert set(BUDGETS) == set(registry.ALGOS)


def test_the_known_optimum_is_the_best_controller() -> None:
    """The problem is as the module doc says: gains at a* end every error in one step."""
    env = OneStepConsensus()
    obs, _ = env.reset(seed=0)
    e = obs[0:3] - obs[6:9]
    for a, want in ((0.0, 0.75), (A_STAR, 0.0)):
        k = 100.0 * math.exp(2 * a)
        _, reward, *_ = env.step(np.concatenate([-k * e, k * e]))
        assert reward == pytest.approx(-(want**2) * float(e @ e) / S**2, rel=1e-6, abs=1e-9)


def _check_learned(name: str) -> None:
    out = learn(name)
    # started at the identity (a = 0), far from the optimum
    np.testing.assert_allclose(out["a0"], 0.0)
    assert out["before"] < -0.3
    # the objective went more than 70 % of the way to its optimum (0) ...
    assert out["after"] > 0.3 * out["before"], out
    # ... because every gain moved to within half its distance of the known optimum
    assert np.all(np.abs(out["a"] - A_STAR) < 0.5 * A_STAR), out
    # and the same seed learns the same (two short runs)
    first, second = learn(name, epochs=2), learn(name, epochs=2)
    assert first["after"] == second["after"] and np.array_equal(first["a"], second["a"])


def test_ppo_learns_the_optimal_gains() -> None:
    """Guards against PPO ascending the wrong way: with the sign of its advantages flipped (the
    rollout buffer's ``advantages`` negated before the update) this test fails."""
    _check_learned("ppo")


def test_ars_learns_the_optimal_gains() -> None:
    """Guards against ARS descending: with the step of ``ARS.tell`` (cnfctl/learners/search/
    ars.py) taken with the opposite sign this test fails."""
    _check_learned("ars")


def test_cma_learns_the_optimal_gains() -> None:
    """Guards against CMA-ES ranking the candidates the wrong way: with ``es.tell`` given the
    returns instead of their negation (CMA-ES minimizes) this test fails."""
    _check_learned("cma")

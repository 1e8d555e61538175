"""CNF policies (docs/learning.md): the Gaussian mean is the core's controller, every parameter
is used, and saved models come back identical. Uses a stand-in env with the dual-arm spaces (no
PyBullet)."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy

from cnfctl.config import compose
from cnfctl.learners.base import silence
from cnfctl.learners.policies.actor_critic import CNFMean, CNFPolicy, GainNoise, policy_spec
from cnfctl.learners.policies.means import split_agents
from cnfctl.learners.ppo.ppo import freeze_policy
from cnfctl.schema import TrainConfig, parse

OBS = gym.spaces.Box(-np.inf, np.inf, (12,), np.float32)
ACT = gym.spaces.Box(-10.0, 10.0, (6,), np.float32)


class SpacesEnv(gym.Env):
    """Random observations with the dual-arm spaces; reward = -|p_s - p_p| (enough to train on)."""

    observation_space = OBS
    action_space = ACT

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def _obs(self):
        return self.np_random.normal(0, 0.2, 12).astype(np.float32)

    def step(self, action):
        self._t += 1
        obs = self._obs()
        reward = -float(np.linalg.norm(obs[0:3] - obs[6:9])) - 1e-3 * float(np.abs(action).sum())
        return obs, reward, False, self._t >= 16, {}


def cfg_for(policy: str, *overrides: str) -> TrainConfig:
    ov = [f"policy={policy}", "algo=ppo", *overrides]
    return parse(compose("train", ov))


def tiny_ppo(policy, policy_kwargs: dict, env=None, **extra) -> PPO:
    """A PPO of 64-step rollouts, 2 epochs of 32-sample minibatches, seed 0, on ``env``
    (default: :class:`SpacesEnv`), with ``extra`` PPO arguments."""
    return PPO(
        policy,
        env if env is not None else SpacesEnv(),
        policy_kwargs=policy_kwargs,
        n_steps=64,
        batch_size=32,
        n_epochs=2,
        seed=0,
        device="cpu",
        **extra,
    )


def make_policy(kind: str, init: str = "xavier", layers: int = 2, **kw) -> CNFPolicy:
    torch.manual_seed(0)
    return CNFPolicy(
        OBS,
        ACT,
        lambda _: 3e-4,
        kind=kind,
        flow_layers=layers,
        flow_init=init,
        stiffness=kw.pop("stiffness", 100.0),
        damping=kw.pop("damping", 10.0),
        **kw,
    )


def random_obs(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return 0.3 * torch.randn(n, 12, generator=g)


@pytest.mark.parametrize("kind", ["cnf_n", "cnf_ti"])
@pytest.mark.parametrize("layers,init", [(0, "identity"), (2, "identity")])
def test_identity_flow_mean_is_linear_consensus(kind, layers, init):
    """Gains convention: identity flow -> u_i = -k (x_i - x_j) - c xdot_i, order [f_s, f_p]."""
    k, c = 37.0, 4.5
    pol = make_policy(kind, init=init, layers=layers, stiffness=k, damping=c)
    obs = random_obs(64)
    p_s, v_s, p_p, v_p = obs[:, 0:3], obs[:, 3:6], obs[:, 6:9], obs[:, 9:12]
    expected = torch.cat([-k * (p_s - p_p) - c * v_s, -k * (p_p - p_s) - c * v_p], dim=1)
    with torch.no_grad():
        got = pol.mean_actions(obs)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


def test_cnf_ti_mean_is_translation_invariant_and_cnf_n_is_not():
    ti, n = make_policy("cnf_ti"), make_policy("cnf_n")
    assert ti.flow.odd and not n.flow.odd
    obs = random_obs(32, seed=1)
    shift = torch.tensor([0.4, -0.3, 0.25])
    moved = obs.clone()
    moved[:, 0:3] += shift
    moved[:, 6:9] += shift
    with torch.no_grad():  # float32: rounding of x_0 - x_1 (shifted) times k = 100
        torch.testing.assert_close(
            ti.mean_actions(moved), ti.mean_actions(obs), rtol=1e-5, atol=1e-4
        )
        assert (n.mean_actions(moved) - n.mean_actions(obs)).abs().max() > 1e-1


def test_mean_matches_the_core_controller_on_split_agents():
    from cnfctl.core import controllers, graphs

    pol = make_policy("cnf_n")
    obs = random_obs(8, seed=2)
    x, xdot = split_agents(obs)
    assert torch.equal(x[:, 0], obs[:, 0:3]) and torch.equal(x[:, 1], obs[:, 6:9])
    assert torch.equal(xdot[:, 0], obs[:, 3:6]) and torch.equal(xdot[:, 1], obs[:, 9:12])
    lap = torch.as_tensor(graphs.laplacian(graphs.adjacency("complete", 2)), dtype=torch.float32)
    with torch.no_grad():
        u = controllers.cnf_n(pol.flow, x, xdot, lap, 100.0, 10.0, "constant")
        torch.testing.assert_close(pol.mean_actions(obs), u.reshape(8, 6))


@pytest.mark.parametrize("kind", ["cnf_n", "cnf_ti"])
@pytest.mark.parametrize("damping_kind", ["constant", "flow"])
def test_every_optimized_parameter_gets_a_gradient_from_the_ppo_loss(kind, damping_kind):
    pol = make_policy(kind, damping_kind=damping_kind)
    assert isinstance(pol.action_net, CNFMean)
    assert not any(isinstance(m, torch.nn.Linear) and m.out_features == 6 for m in pol.modules())
    opt_params = [p for g in pol.optimizer.param_groups for p in g["params"]]
    assert {id(p) for p in opt_params} == {id(p) for p in pol.parameters()}
    assert len(opt_params) == len(list(pol.parameters()))
    # A PPO loss: clipped surrogate + value loss - entropy, on a random batch.
    obs = random_obs(128, seed=3)
    with torch.no_grad():
        actions, _, old_logp = pol(obs)
    adv = torch.randn(128)
    returns = torch.randn(128)
    values, logp, entropy = pol.evaluate_actions(obs, actions + 0.3 * torch.randn_like(actions))
    ratio = torch.exp(logp - old_logp)
    surrogate = torch.min(ratio * adv, torch.clamp(ratio, 0.9, 1.1) * adv)
    loss = (
        -surrogate.mean() + 0.5 * ((returns - values.flatten()) ** 2).mean() - 0.01 * entropy.mean()
    )
    pol.optimizer.zero_grad()
    loss.backward()
    for name, p in pol.named_parameters():
        assert p.grad is not None, f"{name} gets no gradient"
        assert torch.count_nonzero(p.grad) > 0, f"{name} gets a zero gradient"


def test_identity_init_is_trainable():
    """Identity init zeroes the last layers of s and t; the PPO loss still moves them."""
    pol = make_policy("cnf_ti", init="identity")
    obs = random_obs(64, seed=4)
    loss = (pol.mean_actions(obs) * torch.randn(64, 6)).sum()
    loss.backward()
    flow_grads = [p.grad for p in pol.flow.parameters()]
    assert all(g is not None for g in flow_grads)
    assert sum(int(torch.count_nonzero(g)) for g in flow_grads) > 0


def _trained(policy, policy_kwargs, tmp_path):
    env = SpacesEnv()
    model = tiny_ppo(policy, policy_kwargs, env, learning_rate=1e-2)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    silence(model)  # no SB3-<date> folder in the temporary directory
    model.learn(128)
    after = model.policy.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before), "training changed nothing"
    model.save(tmp_path / "model.zip")
    return model, env


@pytest.mark.parametrize("name", ["cnf_n", "cnf_ti", "nn"])
def test_saved_model_loads_back_with_identical_actions(name, tmp_path):
    policy, kwargs = policy_spec(cfg_for(name))
    model, env = _trained(policy, kwargs, tmp_path)
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    assert type(loaded.policy) is type(model.policy)
    obs = random_obs(50, seed=5).numpy()
    a0, _ = model.predict(obs, deterministic=True)
    a1, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a0, a1)
    torch.manual_seed(7)
    s0, _ = model.predict(obs, deterministic=False)
    torch.manual_seed(7)
    s1, _ = loaded.predict(obs, deterministic=False)
    np.testing.assert_array_equal(s0, s1)
    for k, v in model.policy.state_dict().items():
        assert torch.equal(v, loaded.policy.state_dict()[k]), k


def test_policy_spec_follows_the_config():
    pol, kw = policy_spec(cfg_for("cnf_ti"))
    assert pol is CNFPolicy and kw["kind"] == "cnf_ti"
    assert (kw["flow_layers"], kw["flow_hidden"], kw["flow_init"]) == (2, 16, "identity")
    assert kw["net_arch"] == {"pi": [], "vf": [32, 32]} and kw["activation_fn"] is torch.nn.ReLU
    _, kw = policy_spec(cfg_for("cnf_n", "controller.stiffness=55", "flow.layers=3"))
    assert (kw["kind"], kw["flow_layers"], kw["stiffness"]) == ("cnf_n", 3, 55.0)
    pol, kw = policy_spec(cfg_for("nn"))
    assert pol == "MlpPolicy" and kw["net_arch"] == {"pi": [32, 32], "vf": [32, 32]}
    assert kw["log_std_init"] == 0.0


def test_policy_sizes_are_similar():
    """Same value net; the means are tiny either way (the paper's policies are of similar size)."""
    sizes = {}
    for name in ("cnf_n", "cnf_ti", "nn"):
        policy, kwargs = policy_spec(cfg_for(name))
        model = PPO(
            policy,
            SpacesEnv(),
            policy_kwargs=kwargs,
            n_steps=16,
            batch_size=16,
            device="cpu",
            seed=0,
        )
        assert isinstance(model.policy, ActorCriticPolicy)
        vf = sum(
            p.numel() for n_, p in model.policy.named_parameters() if "value" in n_ or "vf" in n_
        )
        sizes[name] = (sum(p.numel() for p in model.policy.parameters()), vf)
    assert len({vf for _, vf in sizes.values()}) == 1
    total = [t for t, _ in sizes.values()]
    assert max(total) < 3 * min(total), sizes


@pytest.mark.parametrize("kind", ["cnf_n", "cnf_ti"])
def test_rollout_forward_agrees_with_the_sb3_distribution(kind):
    """The lean rollout forward samples from, and scores with, the same Gaussian PPO trains on."""
    pol = make_policy(kind, log_std_init=-0.7)
    with torch.no_grad():
        pol.log_std.copy_(torch.linspace(-1.0, 0.5, 6))
        obs = random_obs(4000, seed=6)
        actions, values, logp = pol(obs)
        _, logp_sb3, _ = pol.evaluate_actions(obs, actions)
        # SB3 recomputes (a - mean) in float32, mean ~ 100 N here: ~1e-5 relative cancellation
        torch.testing.assert_close(logp, logp_sb3, rtol=1e-4, atol=2e-3)
        torch.testing.assert_close(values, pol.predict_values(obs))
        mean = pol.mean_actions(obs)
        z = (actions - mean) / pol.log_std.exp()  # standardized noise: N(0, 1) per component
        assert z.mean(0).abs().max() < 0.1 and (z.std(0) - 1).abs().max() < 0.1
        det, _, logp_det = pol(obs, deterministic=True)
        assert torch.equal(det, mean)
        torch.testing.assert_close(logp_det, pol.evaluate_actions(obs, det)[1])


def test_saturation_keeps_the_mean_in_the_action_box_and_survives_save_load(tmp_path):
    plain, sat = make_policy("cnf_ti"), make_policy("cnf_ti", saturation=10.0)
    sat.load_state_dict(plain.state_dict())
    obs = random_obs(256, seed=8)
    with torch.no_grad():
        u, m = plain.mean_actions(obs), sat.mean_actions(obs)
    assert u.abs().max() > 30 and m.abs().max() <= 10  # tanh rounds to 10 in float32
    torch.testing.assert_close(m, 10.0 * torch.tanh(u / 10.0))
    policy, kwargs = policy_spec(cfg_for("cnf_ti", "controller.saturation=${env.force_limit}"))
    assert kwargs["saturation"] == 10.0
    model, _ = _trained(policy, kwargs, tmp_path)
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    assert loaded.policy.action_net.saturation == 10.0
    a0, _ = model.predict(obs.numpy(), deterministic=True)
    np.testing.assert_array_equal(a0, loaded.predict(obs.numpy(), deterministic=True)[0])


@pytest.mark.parametrize("name", ["cnf_ti", "nn"])
def test_gsde_exploration_trains_saves_and_reloads(name, tmp_path):
    cfg = cfg_for(name, "algo.use_sde=true", "algo.sde_sample_freq=4", "algo.sde_full_std=false")
    policy, kwargs = policy_spec(cfg)
    model = tiny_ppo(policy, kwargs, use_sde=True, sde_sample_freq=4)
    before = model.policy.log_std.detach().clone()
    silence(model)
    model.learn(128)
    assert model.policy.log_std.shape == (12 if name == "cnf_ti" else 32, 1)  # per latent feature
    assert not torch.equal(before, model.policy.log_std)
    if name == "cnf_ti":
        assert isinstance(model.policy.action_net, CNFMean)
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    obs = random_obs(20, seed=9).numpy()
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )


def _gains_model(tmp_path=None, *overrides):
    cfg = cfg_for("cnf_ti", "exploration=gains", *overrides)
    policy, kwargs = policy_spec(cfg)
    return tiny_ppo(policy, kwargs, use_sde=True, sde_sample_freq=16)


def test_gain_exploration_is_a_random_feedback_on_the_relative_position():
    """exploration=gains: a = mean + theta^T (p_s - p_p) / scale + white noise; theta held."""
    model = _gains_model()
    pol = model.policy
    assert isinstance(pol.action_dist, GainNoise) and pol.log_std.shape == (3, 6)
    scale, white = pol._cnf_kwargs["sde_feature_scale"], pol._cnf_kwargs["sde_white_std"]
    assert (scale, white) == (0.05, 0.5)
    obs = random_obs(20000, seed=10)
    with torch.no_grad():
        pol.log_std.copy_(torch.linspace(-1.0, 0.5, 18).view(3, 6))
        pol.reset_noise(1)  # one exploration matrix theta (3, 6)
        theta = pol.action_dist.exploration_mat
        mean = pol.mean_actions(obs)
        actions, _, logp = pol(obs)
        e = (obs[:, 0:3] - obs[:, 6:9]) / scale
        white_part = actions - mean - e @ theta  # what is left must be N(0, white^2), per step
        assert abs(float(white_part.std()) - white) < 0.01
        assert abs(float(white_part.mean())) < 0.01
        # the log-probability is the per-step Gaussian of variance (e^2 @ sigma^2) + white^2
        var = (e**2) @ pol.log_std.exp() ** 2 + white**2
        ref = torch.distributions.Normal(mean, var.sqrt()).log_prob(actions).sum(-1)
        torch.testing.assert_close(logp, ref, rtol=1e-4, atol=1e-3)
        # at consensus (p_s = p_p) only the white floor is left
        at = obs.clone()
        at[:, 6:9] = at[:, 0:3]
        a_at, _, _ = pol(at)
        assert abs(float((a_at - pol.mean_actions(at)).std()) - white) < 0.01


def test_gain_exploration_trains_saves_and_reloads(tmp_path):
    model = _gains_model()
    silence(model)
    model.learn(128)
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    assert isinstance(loaded.policy.action_dist, GainNoise)
    assert loaded.policy._cnf_kwargs == model.policy._cnf_kwargs
    obs = random_obs(20, seed=11).numpy()
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )


@pytest.mark.parametrize("name", ["cnf_ti", "nn"])
def test_frozen_policy_updates_only_the_value_function(name):
    """algo.policy_warmup_epochs: a frozen update moves the value net and nothing else."""
    policy, kwargs = policy_spec(cfg_for(name))
    model = tiny_ppo(policy, kwargs, learning_rate=1e-2)
    value = {n for n, _ in model.policy.named_parameters() if "value_net" in n}
    assert value
    before = {n: p.detach().clone() for n, p in model.policy.named_parameters()}
    freeze_policy(model, True)
    silence(model)
    model.learn(64)
    for n, p in model.policy.named_parameters():
        assert torch.equal(before[n], p) != (n in value), n
    freeze_policy(model, False)
    model.learn(64, reset_num_timesteps=False)
    assert not torch.equal(before["log_std"], model.policy.log_std)


@pytest.mark.parametrize("layers", [0, 2])
def test_axis_scaled_flow_starts_as_linear_consensus_and_round_trips(layers, tmp_path):
    """flow.axis_scale=true: the per-axis log-scale is trained with the flow and saved with it."""
    from cnfctl.core.axis_scale import AxisScaledFlow

    cfg = cfg_for("cnf_ti", "flow.axis_scale=true", f"flow.layers={layers}")
    policy, kwargs = policy_spec(cfg)
    assert kwargs["flow_axis_scale"] is True
    model, _ = _trained(policy, kwargs, tmp_path)
    assert isinstance(model.policy.flow, AxisScaledFlow)
    raw = model.policy.flow.raw
    assert any(raw is p for g in model.policy.optimizer.param_groups for p in g["params"])
    assert bool(raw.detach().abs().gt(0).any()), "the log-scale did not train"
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    obs = random_obs(30, seed=12).numpy()
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )
    fresh = make_policy("cnf_ti", init="identity", layers=layers, flow_axis_scale=True)
    x = random_obs(10, seed=13)
    with torch.no_grad():
        xs, xd = split_agents(x)
        expected = torch.cat(
            [
                -100 * (xs[:, 0] - xs[:, 1]) - 10 * xd[:, 0],
                100 * (xs[:, 0] - xs[:, 1]) - 10 * xd[:, 1],
            ],
            -1,
        )
        torch.testing.assert_close(fresh.mean_actions(x), expected, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("layers", [0, 2])
def test_axis_gains_start_the_policy_at_the_linear_best_reference(layers):
    """flow.axis_gains=K: the untrained CNF-TI policy (identity couplings) acts as the reference
    linear consensus with those per-axis gains (conf/references.yaml, linear_best)."""
    from cnfctl.config import load_defaults
    from cnfctl.experiments.evaluation.references import load_reference

    gains = list(load_defaults("references")["linear_best"]["k"])
    axis_gains = "flow.axis_gains=[" + ",".join(map(str, gains)) + "]"
    overrides = ["flow.axis_scale=true", f"flow.layers={layers}", axis_gains]
    policy, kwargs = policy_spec(cfg_for("cnf_ti", *overrides))
    assert kwargs["flow_axis_gains"] == [float(g) for g in gains]
    model = policy(OBS, ACT, lambda _: 3e-4, **kwargs)
    obs = random_obs(40, seed=14) * 0.005  # within the force limits of both
    ref = load_reference("linear_best")
    expected = np.stack([ref.predict(o)[0] for o in obs.numpy()])
    assert np.abs(expected).max() < 10.0
    with torch.no_grad():
        np.testing.assert_allclose(model.mean_actions(obs).numpy(), expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("flow.axis_gains=[1000,50]", "must be null or 3 positive gains"),
        ("flow.axis_gains=[1000,0,50]", "must be null or 3 positive gains"),
        ("flow.axis_gains=[1e6,1000,50]", "too far from controller.stiffness=100.0"),
    ],
)
def test_bad_axis_gains_are_one_line_errors(override, message):
    from cnfctl.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        cfg_for("cnf_ti", "flow.axis_scale=true", override)
    with pytest.raises(ConfigError, match="needs flow.axis_scale=true"):
        cfg_for("cnf_ti", "flow.axis_gains=[1000,1000,50]")


ORDERS = ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx"]


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("kind", ["cnf_n", "cnf_ti"])
def test_every_flow_order_starts_as_linear_consensus(kind, order):
    """At the identity flow the axes' order cannot matter (a wrong inverse permutation would)."""
    from cnfctl.learners.policies.means import build_cnf_mean

    mean = build_cnf_mean(kind, flow_layers=1, flow_order=order, stiffness=37.0, damping=4.5)
    obs = random_obs(16, seed=3)
    p_s, v_s, p_p, v_p = obs[:, 0:3], obs[:, 3:6], obs[:, 6:9], obs[:, 9:12]
    expected = torch.cat([-37.0 * (p_s - p_p) - 4.5 * v_s, -37.0 * (p_p - p_s) - 4.5 * v_p], 1)
    with torch.no_grad():
        torch.testing.assert_close(mean(obs), expected, rtol=1e-5, atol=1e-5)


class _Permuted(torch.nn.Module):
    """φ(x) = Pᵀ φ_c(P x), J = Pᵀ J_c(P x) P: docs/method.md F6 written out."""

    def __init__(self, flow: torch.nn.Module, perm: list[int]) -> None:
        super().__init__()
        self.flow, self.perm, self.odd, self.d = flow, perm, flow.odd, flow.d
        self.inv = [perm.index(i) for i in range(len(perm))]

    def forward(self, x):
        phi, jac = self.flow(x[..., self.perm])
        return phi[..., self.inv], jac[..., self.inv, :][..., :, self.inv]


@pytest.mark.parametrize("damping_kind", ["constant", "flow"])
@pytest.mark.parametrize("kind", ["cnf_n", "cnf_ti"])
def test_flow_order_is_the_permuted_flow_in_the_core_law(kind, damping_kind):
    from cnfctl.core import controllers, graphs
    from cnfctl.learners.policies.means import build_cnf_mean

    mean = build_cnf_mean(
        kind,
        flow_layers=1,
        flow_hidden=8,
        flow_init="xavier",
        flow_order="yzx",
        damping_kind=damping_kind,
    ).double()
    assert mean.perm == [1, 2, 0]
    flow = _Permuted(mean.flow, mean.perm)
    obs = random_obs(8, seed=4).double()
    x, xdot = split_agents(obs)
    with torch.no_grad():
        if kind == "cnf_ti":
            u = controllers.cnf_ti(flow, x, xdot, mean.stiffness, mean.damping, damping_kind)
        else:
            lap = torch.as_tensor(graphs.laplacian(graphs.adjacency("complete", 2)))
            u = controllers.cnf_n(
                flow, x, xdot, lap.double(), mean.stiffness, mean.damping, damping_kind
            )
        torch.testing.assert_close(mean(obs), u.reshape(8, 6), rtol=1e-9, atol=1e-9)


def test_a_flow_order_that_is_not_a_permutation_is_refused():
    from cnfctl.errors import ConfigError
    from cnfctl.learners.policies.means import build_cnf_mean

    with pytest.raises(ConfigError, match="flow.order='xxz' is invalid; it must be a permutation"):
        build_cnf_mean("cnf_ti", flow_order="xxz")


def test_ppo_with_the_couplings_only_keeps_the_fixed_gains(tmp_path):
    """algo.search=couplings under PPO: the update moves the couplings, the log-std and the value
    net, never the per-axis scale, so the gains stay K = diag(flow.axis_gains) — through a
    value-only warm-up and unfreeze, and after save/load."""
    gains = "flow.axis_gains=[1000,1000,150]"
    cfg = cfg_for("cnf_ti", "flow.axis_scale=true", gains, "algo.search=couplings")
    policy, kwargs = policy_spec(cfg)
    assert kwargs["fixed_axis_scale"] is True
    model = tiny_ppo(policy, kwargs, learning_rate=1e-2)
    silence(model)
    raw = model.policy.flow.raw
    start = raw.detach().clone()
    heads = {n: p.detach().clone() for n, p in model.policy.named_parameters() if n.endswith("_W3")}
    assert all(raw is not p for g in model.policy.optimizer.param_groups for p in g["params"])
    freeze_policy(model, True)
    model.learn(64)
    freeze_policy(model, False)
    model.learn(128, reset_num_timesteps=False)
    assert torch.equal(raw.detach(), start)
    K = 100.0 * torch.exp(2 * model.policy.flow.log_scale.detach())
    torch.testing.assert_close(K, torch.tensor([1000.0, 1000.0, 150.0]), rtol=1e-5, atol=1e-3)
    assert any(not torch.equal(p, model.policy.get_parameter(n)) for n, p in heads.items())
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    assert loaded.policy.fixed_parameters() and not loaded.policy.flow.raw.requires_grad


def test_ppo_search_couplings_needs_the_axis_scale():
    from cnfctl.errors import ConfigError

    with pytest.raises(ConfigError, match="it needs flow.axis_scale=true"):
        cfg_for("cnf_ti", "algo.search=couplings")
    with pytest.raises(ConfigError, match="needs a CNF policy"):
        cfg_for("nn", "algo.search=couplings")
    with pytest.raises(ConfigError, match="did you mean 'couplings'"):
        cfg_for("cnf_ti", "algo.search=coupling")


@pytest.mark.parametrize("kind", ["cnf_ti", "cnf_n"])
def test_a_damping_per_axis_damps_each_world_axis_by_its_own_gain(kind: str) -> None:
    """controller.axis_damping=[c_x, c_y, c_z]: with every entry c it is damping=c; with
    c_z raised by dc, only the z forces change, by -dc ż_i (constant damping diag(c), in world
    axes also when the flow sees them reordered)."""
    from cnfctl.learners.policies.means import build_cnf_mean

    torch.manual_seed(0)
    kw = {"flow_layers": 1, "flow_hidden": 8, "flow_init": "xavier", "flow_order": "zxy"}
    plain = build_cnf_mean(kind, damping=10.0, **kw)
    state = plain.state_dict()
    same = build_cnf_mean(kind, damping=10.0, axis_damping=[10.0, 10.0, 10.0], **kw)
    raised = build_cnf_mean(kind, damping=10.0, axis_damping=[10.0, 10.0, 25.0], **kw)
    same.load_state_dict(state)
    raised.load_state_dict(state)
    obs = 0.2 * torch.randn(64, 12)
    with torch.no_grad():
        u, u_same, u_raised = plain(obs), same(obs), raised(obs)
    torch.testing.assert_close(u_same, u)  # to rounding (a fused add for a number c)
    zdot = obs[:, [5, 11]]  # the agents' vertical velocities (obs = p_s, v_s, p_p, v_p)
    torch.testing.assert_close(u_raised[:, [2, 5]], u[:, [2, 5]] - 15.0 * zdot)
    torch.testing.assert_close(u_raised[:, [0, 1, 3, 4]], u[:, [0, 1, 3, 4]])


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["controller.axis_damping=[10,20]"],
            "controller.axis_damping=[10.0, 20.0] must be null or 3",
        ),
        (["controller.axis_damping=[10,0,20]"], "must be null or 3 positive dampings"),
        (
            ["controller.axis_damping=[10,10,20]", "controller.damping_kind=flow"],
            "it needs controller.damping_kind=constant",
        ),
    ],
)
def test_a_bad_damping_per_axis_is_one_line(overrides: list[str], message: str) -> None:
    from cnfctl.config import compose
    from cnfctl.errors import ConfigError
    from cnfctl.schema import parse

    with pytest.raises(ConfigError, match=re.escape(message)):
        parse(compose("train", overrides))

"""The population mean of parameter-space search equals the torch policy, candidate by candidate,
on both paths (numba kernels and the numpy reference)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from cnfctl.core.flows import KERNEL_MODES, kernels
from cnfctl.learners.policies.means import MLPMean, build_cnf_mean
from cnfctl.learners.search.population import PopulationMean

CNF_CASES = [
    (kind, layers, axis, damping, sat, length)
    for kind, layers, axis, damping, sat, length in itertools.product(
        ("cnf_ti", "cnf_n"),
        (0, 1, 2),
        (False, True),
        ("constant", "flow"),
        (None, 10.0),
        (1.0, 0.05),
    )
    if layers > 0 or axis  # flow.layers=0 without the axis scale has no parameters
]


@pytest.fixture(autouse=True)
def seeded() -> None:
    """The xavier initialisations draw from torch's global generator: seeded per test, so that a
    case is the same draw whichever tests ran before it in the worker (unseeded, an occasional
    draw with Jacobian entries ~10^2 made the cancelling terms of the law differ between the
    numpy and torch summation orders by ~10^-9 relative)."""
    torch.manual_seed(0)


@pytest.fixture(autouse=True, params=KERNEL_MODES)
def path(request: pytest.FixtureRequest) -> str:
    """Runs the test with the numba kernels, then with the numpy reference (the torch module the
    results are compared with runs on the reference path)."""
    with kernels(request.param):
        yield request.param


def _check(mean: torch.nn.Module, scale: float = 0.3, P: int = 4, R: int = 3) -> None:
    """Every candidate's forces from the batched call equal the module with its vector loaded."""
    mean = mean.double()
    pop = PopulationMean(mean)
    g = torch.Generator().manual_seed(0)
    base = torch.nn.utils.parameters_to_vector(mean.parameters()).detach()
    W = base[None] + scale * torch.randn(P, pop.n_params, generator=g, dtype=torch.float64)
    obs = 0.3 * torch.randn(P, R, 12, generator=g, dtype=torch.float64)
    out = pop(W.numpy(), obs.numpy())
    assert out.shape == (P, R, 6)
    for p in range(P):
        torch.nn.utils.vector_to_parameters(W[p], mean.parameters())
        with torch.no_grad(), kernels("reference"):
            ref = mean(obs[p]).numpy()
        np.testing.assert_allclose(out[p], ref, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("case", CNF_CASES, ids=lambda c: "-".join(map(str, c)))
def test_cnf_population_matches_the_policy_mean(case: tuple) -> None:
    kind, layers, axis, damping, sat, length = case
    mean = build_cnf_mean(
        kind,
        flow_layers=layers,
        flow_hidden=8,
        flow_axis_scale=axis,
        flow_length_scale=length,
        damping_kind=damping,
        saturation=sat,
        flow_init="xavier",
    )
    _check(mean)


@pytest.mark.parametrize("order", ["yxz", "yzx", "zxy"])
@pytest.mark.parametrize("kind", ["cnf_ti", "cnf_n"])
def test_population_with_a_flow_order_matches_the_policy_mean(kind: str, order: str) -> None:
    """flow.order (docs/method.md, F6): the batched law reorders the axes like the module."""
    mean = build_cnf_mean(
        kind, flow_layers=1, flow_hidden=8, flow_order=order, saturation=10.0, flow_init="xavier"
    )
    _check(mean)


@pytest.mark.parametrize("order", ["xyz", "zxy"])
@pytest.mark.parametrize("kind", ["cnf_ti", "cnf_n"])
def test_population_with_a_damping_per_axis_matches_the_policy_mean(kind: str, order: str) -> None:
    """controller.axis_damping: D' = diag(c_x, c_y, c_z) in world axes, on both paths and with the
    flow's axes reordered (F6)."""
    mean = build_cnf_mean(
        kind, flow_layers=1, flow_hidden=8, flow_order=order, axis_damping=[5.0, 10.0, 30.0],
        flow_init="xavier",
    )  # fmt: skip
    _check(mean)


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu", "selu"])
def test_mlp_population_matches_the_policy_mean(activation: str) -> None:
    mean = MLPMean(12, 6, [7, 5], activation)
    _check(mean, scale=1.0)


def test_identity_start_is_linear_consensus_for_every_candidate_at_w0() -> None:
    """At the unperturbed start vector the CNF-TI mean is u = ∓k e − c v whatever the depth."""
    mean = build_cnf_mean("cnf_ti", flow_layers=2, flow_hidden=16, flow_axis_scale=True).double()
    pop = PopulationMean(mean)
    w0 = torch.nn.utils.parameters_to_vector(mean.parameters()).detach().numpy()
    obs = np.random.default_rng(1).normal(size=(2, 5, 12)) * 0.2
    u = pop(np.stack([w0, w0]), obs)
    e = obs[..., 0:3] - obs[..., 6:9]
    expect = np.concatenate(
        [-100.0 * e - 10.0 * obs[..., 3:6], 100.0 * e - 10.0 * obs[..., 9:12]], -1
    )
    np.testing.assert_allclose(u, expect, rtol=1e-12, atol=1e-12)


def test_cnf_ti_population_is_translation_invariant_and_antisymmetric() -> None:
    """CNF-TI depends on p_s − p_p only, and the two agents' stiffness forces are opposite."""
    mean = build_cnf_mean("cnf_ti", flow_layers=2, flow_hidden=8, flow_init="xavier").double()
    pop = PopulationMean(mean)
    rng = np.random.default_rng(2)
    W = rng.normal(size=(3, pop.n_params)) * 0.5
    obs = rng.normal(size=(3, 4, 12)) * 0.2
    obs[..., 3:6] = obs[..., 9:12] = 0.0  # no damping term: u_s = −u_p
    shifted = obs.copy()
    shift = rng.normal(size=3)
    shifted[..., 0:3] += shift
    shifted[..., 6:9] += shift
    u, v = pop(W, obs), pop(W, shifted)
    np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u[..., :3], -u[..., 3:], rtol=1e-12, atol=1e-12)


def test_wrong_weight_shape_is_refused() -> None:
    pop = PopulationMean(build_cnf_mean("cnf_ti", flow_layers=1, flow_hidden=8))
    with pytest.raises(ValueError, match="expected"):
        pop(np.zeros((2, pop.n_params + 1)), np.zeros((2, 1, 12)))


def _search_policy(search: str, **kwargs: object):
    """A float64 CNF-TI :class:`MeanPolicy` with the per-axis scale and ``search``."""
    from gymnasium import spaces

    from cnfctl.learners.policies.means import MeanPolicy

    obs_space, act_space = spaces.Box(-10, 10, (12,)), spaces.Box(-10, 10, (6,))
    return MeanPolicy(
        obs_space, act_space, kind="cnf_ti", flow_axis_scale=True, search=search, **kwargs
    ).double()


def _assert_population_equals_module(pol, seed: int) -> None:
    """The population mean of the searched vector, perturbed, equals the module with only the
    searched parameters changed (float64, 1e-10)."""
    pop = PopulationMean(pol.mean, pol.searched())
    w = torch.nn.utils.parameters_to_vector(pol.parameters()).detach()
    w = w + 0.3 * torch.randn(
        w.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
    )
    obs = 0.2 * torch.randn(1, 4, 12, dtype=torch.float64)
    out = pop(w[None].numpy(), obs.numpy())
    torch.nn.utils.vector_to_parameters(w, pol.parameters())
    with torch.no_grad():
        ref = pol.mean(obs[0]).numpy()
    np.testing.assert_allclose(out[0], ref, rtol=1e-10, atol=1e-10)


def test_searching_the_heads_only_keeps_the_hidden_layers_fixed() -> None:
    """search=heads: the vector holds the output layers and the axis scale; the population mean
    with those entries perturbed equals the module with only those parameters changed."""
    pol = _search_policy("heads")
    names = pol.searched()
    assert names and all(n.endswith(("_W3", "raw")) for n in names)  # odd flow: no b3
    n = sum(p.numel() for p in pol.parameters())
    assert n == 4 * 2 * 16 * 3 // 2 + 3  # 4 couplings: s, t heads of 16 x (2 or 1), + 3 scales
    assert PopulationMean(pol.mean, names).n_params == n
    assert n < sum(p.numel() for p in pol.mean.parameters()) / 10
    _assert_population_equals_module(pol, seed=3)


def test_searching_the_couplings_keeps_the_axis_gains_fixed() -> None:
    """search=couplings: every parameter but the per-axis scale, which stays at axis_gains; the
    population mean with the couplings perturbed equals the module with only those changed."""
    gains = [1000.0, 1000.0, 100.0]
    pol = _search_policy("couplings", flow_axis_gains=gains)
    names = pol.searched()
    every = [n for n, _ in pol.mean.named_parameters()]
    assert [n for n in every if n not in names] == ["flow.raw"]
    _assert_population_equals_module(pol, seed=4)
    K = 100.0 * torch.exp(2 * pol.mean.flow.log_scale)  # still the start gains
    np.testing.assert_allclose(K.detach().numpy(), gains, rtol=1e-6)


def test_paths_agree_at_the_ars_setting() -> None:
    """CNF-TI 2 x 16 with the axis scale, 32 candidates, one observation each: the numba kernels
    equal the numpy reference (float64, 1e-10)."""
    mean = build_cnf_mean(
        "cnf_ti",
        flow_layers=2,
        flow_hidden=16,
        flow_axis_scale=True,
        damping_kind="flow",
        saturation=30.0,
        flow_init="xavier",
    ).double()
    pop = PopulationMean(mean)
    rng = np.random.default_rng(3)
    w0 = torch.nn.utils.parameters_to_vector(mean.parameters()).detach().numpy()
    W = w0 + 0.3 * rng.normal(size=(32, pop.n_params))
    obs = 0.3 * rng.normal(size=(32, 1, 12))
    with kernels("numba"):
        fast = pop(W, obs)
    with kernels("reference"):
        ref = pop(W, obs)
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-10)

"""Property tests of the flow φ (docs/method.md, The flow): bijectivity, exact Jacobian, oddness,
trainability. Every test runs on both paths: the numba kernels and the torch reference."""

from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from cnfctl.core.flows import KERNEL_MODES, Flow, kernels, kernels_enabled, set_kernels
from cnfctl.errors import ConfigError

DIMS = (1, 2, 3, 6)
DEPTHS = (0, 1, 2, 3)
ALL = list(itertools.product(DIMS, DEPTHS, (False, True), ("identity", "xavier")))


@pytest.fixture(autouse=True, params=KERNEL_MODES)
def path(request: pytest.FixtureRequest) -> str:
    """Runs the test with the numba fast path, then with the torch reference."""
    with kernels(request.param):
        yield request.param


def close(a: torch.Tensor, b: torch.Tensor, tol: float) -> bool:
    """``|a - b| <= tol (1 + max |b|)``: agreement to ``tol`` relative to the scale of ``b``."""
    a, b = a.detach(), b.detach()
    return bool(((a - b).abs() <= tol * (1.0 + b.abs().max())).all())


# The kernels' exp is a polynomial (relative error ~3e-14): the fast path agrees with the
# reference to 1e-10 relative to the scale in float64, the reference with itself to 1e-12.
def tol64(path: str) -> float:
    return 1e-10 if path == "numba" else 1e-12


def _ids(case: tuple) -> str:
    d, layers, odd, init = case
    return f"d{d}-L{layers}-{'odd' if odd else 'plain'}-{init}"


def make_flow(
    d: int, layers: int, odd: bool, init: str, seed: int = 0, perturb: float = 0.3
) -> Flow:
    """A float64 flow; identity-initialized flows are perturbed (as after training) so that the
    properties are checked on a non-trivial map."""
    torch.manual_seed(seed)
    flow = Flow(d, layers=layers, hidden=8, odd=odd, init=init).double()
    if init == "identity" and perturb:
        with torch.no_grad():
            for p in flow.parameters():
                p.add_(perturb * torch.randn_like(p))
    return flow


def randomize_all(flow: Flow, scale: float = 0.7, seed: int = 1) -> Flow:
    """Every parameter (biases included) random: oddness must not rely on zero biases."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in flow.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return flow


def reference_jacobian(flow: Flow, x: torch.Tensor) -> torch.Tensor:
    """Per-point Jacobians by reverse-mode autograd on ``flow.phi`` (x of shape (n, d))."""
    return torch.stack([torch.autograd.functional.jacobian(flow.phi, xi) for xi in x])


@pytest.mark.parametrize("case", ALL, ids=_ids)
@pytest.mark.parametrize("n", [1, 64])
def test_inverse_roundtrip(case: tuple, n: int) -> None:
    flow = make_flow(*case)
    x = 2.0 * torch.randn(n, flow.d, dtype=torch.float64)
    y = flow.phi(x)
    assert torch.allclose(flow.inverse(y), x, atol=1e-10, rtol=0)
    assert torch.allclose(flow.phi(flow.inverse(x)), x, atol=1e-8, rtol=0)


@pytest.mark.parametrize("case", ALL, ids=_ids)
@pytest.mark.parametrize("n", [1, 5])
def test_jacobian_matches_autograd(case: tuple, n: int, path: str) -> None:
    flow = make_flow(*case)
    x = 1.5 * torch.randn(n, flow.d, dtype=torch.float64)
    phi, jac = flow(x)
    assert phi.shape == (n, flow.d) and jac.shape == (n, flow.d, flow.d)
    assert close(phi, flow.phi(x), tol64(path))
    assert close(jac, reference_jacobian(flow, x), 1e-10)


@pytest.mark.parametrize("d", DIMS)
def test_float32_jacobian_and_leading_dims(d: int) -> None:
    torch.manual_seed(3)
    flow = Flow(d, layers=2, hidden=16, odd=False, init="xavier")
    x = torch.randn(2, 3, 4, d)
    phi, jac = flow(x)
    assert phi.shape == (2, 3, 4, d) and jac.shape == (2, 3, 4, d, d)
    flat_phi, flat_jac = flow(x.reshape(-1, d))
    assert torch.allclose(phi.reshape(-1, d), flat_phi, atol=1e-6)
    ref = reference_jacobian(flow, x.reshape(-1, d))
    assert torch.allclose(jac.reshape(-1, d, d), ref, atol=1e-5)
    assert torch.allclose(flow.inverse(phi), x, atol=1e-3)  # float32, |phi| ~ 30


@pytest.mark.parametrize("d", DIMS)
@pytest.mark.parametrize("layers", DEPTHS)
@pytest.mark.parametrize("weights", ["xavier", "all-random"])
@pytest.mark.parametrize("n", [1, 7])
def test_odd_flow_is_antipodal_equivariant(d: int, layers: int, weights: str, n: int) -> None:
    flow = make_flow(d, layers, odd=True, init="xavier")
    if weights == "all-random":
        randomize_all(flow)
    x = 2.0 * torch.randn(n, d, dtype=torch.float64)
    phi, jac = flow(x)
    phi_neg, jac_neg = flow(-x)
    assert torch.allclose(phi_neg, -phi, atol=1e-12, rtol=0)
    assert torch.allclose(jac_neg, jac, atol=1e-12, rtol=0)
    zero_phi, _ = flow(torch.zeros(n, d, dtype=torch.float64))
    assert torch.allclose(zero_phi, torch.zeros(n, d, dtype=torch.float64), atol=1e-14, rtol=0)


def test_plain_flow_is_not_odd() -> None:
    """The odd tests would be vacuous if every flow were odd: a plain random flow is not."""
    flow = randomize_all(make_flow(3, 2, odd=False, init="xavier"))
    x = torch.randn(8, 3, dtype=torch.float64)
    assert not torch.allclose(flow.phi(-x), -flow.phi(x), atol=1e-3)
    assert flow.phi(torch.zeros(1, 3, dtype=torch.float64)).abs().max() > 1e-3


@pytest.mark.parametrize("d", DIMS)
@pytest.mark.parametrize("odd", [False, True])
def test_identity_init_is_identity(d: int, odd: bool) -> None:
    flow = make_flow(d, 2, odd=odd, init="identity", perturb=0.0)
    x = torch.randn(9, d, dtype=torch.float64)
    phi, jac = flow(x)
    assert torch.equal(phi, x)
    assert torch.equal(jac, torch.eye(d, dtype=torch.float64).expand(9, d, d))


def _loss(flow: Flow, seed: int = 5) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(16, flow.d, generator=g, dtype=torch.float64)
    phi, jac = flow(x)
    w_phi = torch.randn(phi.shape, generator=g, dtype=torch.float64)
    w_jac = torch.randn(jac.shape, generator=g, dtype=torch.float64)
    return (w_phi * phi).sum() + (w_jac * jac).sum()


@pytest.mark.parametrize("d", DIMS)
@pytest.mark.parametrize("layers", [1, 2, 3])
@pytest.mark.parametrize("odd", [False, True])
def test_gradients_reach_every_parameter(d: int, layers: int, odd: bool) -> None:
    flow = make_flow(d, layers, odd=odd, init="xavier")
    _loss(flow).backward()
    for name, p in flow.named_parameters():
        assert p.grad is not None and p.grad.abs().max() > 0, name


@pytest.mark.parametrize("d", DIMS)
@pytest.mark.parametrize("odd", [False, True])
def test_identity_init_is_trainable(d: int, odd: bool) -> None:
    """At the identity only the last layers get a gradient (the others are multiplied by them);
    after one SGD step every parameter does."""
    flow = make_flow(d, 2, odd=odd, init="identity", perturb=0.0)
    _loss(flow).backward()
    for name, p in flow.named_parameters():
        last = name.endswith(("W3", "b3"))
        assert (p.grad.abs().max() > 0) == last, name
    with torch.no_grad():
        for p in flow.parameters():
            p.sub_(0.1 * p.grad)
    flow.zero_grad()
    _loss(flow).backward()
    for name, p in flow.named_parameters():
        assert p.grad.abs().max() > 0, name


def _first_raw_log_scale(flow: Flow, x: torch.Tensor) -> torch.Tensor:
    """The unbounded s-network output of the first coupling, recomputed from its parameters."""
    W1, b1, W2, b2, W3, b3 = (
        getattr(flow, f"c0_{n}")[0] for n in ("W1", "b1", "W2", "b2", "W3", "b3")
    )
    c = x[:, : flow.d // 2] if flow.d > 1 else torch.ones(1, 1, dtype=x.dtype)
    a = torch.selu(torch.selu(c @ W1 + b1) @ W2 + b2)
    return a @ W3 + b3


@pytest.mark.parametrize("d", DIMS)
def test_large_weights_stay_finite(d: int) -> None:
    """Weights 30x Xavier push the raw log-scale far beyond float32's exp() overflow (~88); the
    bounded scale keeps φ and J finite."""
    torch.manual_seed(11)
    flow = Flow(d, layers=2, hidden=16, init="xavier", scale_bound=2.0)
    with torch.no_grad():
        for p in flow.parameters():
            p.mul_(30.0).add_(torch.randn_like(p))
    x = 3.0 * torch.randn(64, d)
    raw = _first_raw_log_scale(flow, x)
    assert raw.abs().max() > 200 and not torch.isfinite(torch.exp(raw)).all()
    phi, jac = flow(x)
    assert torch.isfinite(phi).all() and torch.isfinite(jac).all()
    odd = Flow(d, layers=2, hidden=16, odd=True, init="xavier")
    with torch.no_grad():
        for p in odd.parameters():
            p.mul_(30.0).add_(torch.randn_like(p))
    phi, jac = odd(x)
    assert torch.isfinite(phi).all() and torch.isfinite(jac).all()


@pytest.mark.parametrize("d", DIMS)
@pytest.mark.parametrize("odd", [False, True])
def test_log_det_is_bounded_by_scale_bound(d: int, odd: bool) -> None:
    """Each layer transforms every coordinate once with |s| <= bound: |log det J| <= layers d bound
    (weights large enough to saturate the tanh, small enough for an accurate float64 det)."""
    layers, bound = 2, 0.5
    flow = randomize_all(
        Flow(d, layers=layers, hidden=16, odd=odd, init="xavier", scale_bound=bound).double(),
        scale=1.0,
    )
    x = torch.randn(200, d, dtype=torch.float64)
    logdet = torch.linalg.slogdet(flow(x)[1])
    assert (logdet.sign > 0).all()
    assert (logdet.logabsdet.abs() <= layers * d * bound + 1e-6).all()


def test_depth_zero_has_no_parameters_and_attributes() -> None:
    flow = Flow(4, layers=0)
    assert flow.num_parameters() == 0
    assert (flow.d, flow.odd, flow.layers) == (4, False, 0)
    assert Flow(3, layers=2, hidden=16, odd=True).num_parameters() > 0


def test_state_dict_roundtrip_preserves_function() -> None:
    a = make_flow(3, 2, odd=True, init="xavier", seed=4)
    b = Flow(3, layers=2, hidden=8, odd=True, init="identity").double()
    b.load_state_dict(a.state_dict())
    x = torch.randn(6, 3, dtype=torch.float64)
    assert torch.equal(a(x)[0], b(x)[0]) and torch.equal(a(x)[1], b(x)[1])


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"d": 0}, "d=0"),
        ({"d": 2.5}, "d=2.5"),
        ({"d": 3, "layers": -1}, "layers=-1"),
        ({"d": 3, "hidden": 0}, "hidden=0"),
        ({"d": 3, "init": "orthogonal"}, "orthogonal"),
        ({"d": 3, "scale_bound": 0.0}, "scale_bound=0.0"),
        ({"d": 3, "scale_bound": 1e9}, "scale_bound=1000000000.0"),
    ],
)
def test_bad_arguments_raise_config_error(kwargs: dict, word: str) -> None:
    with pytest.raises(ConfigError) as err:
        Flow(**kwargs)
    assert word in str(err.value) and "\n" not in str(err.value)


def test_wrong_input_dimension_raises() -> None:
    with pytest.raises(ConfigError, match="expected d=3"):
        Flow(3)(torch.zeros(2, 4))


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    d=st.integers(1, 6),
    layers=st.integers(1, 3),
    odd=st.booleans(),
    scale=st.floats(0.05, 1.0),
    seed=st.integers(0, 2**16),
    n=st.integers(1, 4),
)
def test_random_flows_are_exact_diffeomorphisms(
    d: int, layers: int, odd: bool, scale: float, seed: int, n: int
) -> None:
    flow = randomize_all(
        Flow(d, layers=layers, hidden=8, odd=odd, init="xavier").double(), scale=scale, seed=seed
    )
    x = torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    phi, jac = flow(x)
    # Random weights can make φ numerically degenerate (cond(J) ~ 1e14); nothing is checkable
    # in float64 there. Otherwise round-off grows with |φ|: a tolerance relative to it.
    assume(bool((torch.linalg.cond(jac.detach()) < 1e7).all()))
    tol = 1e-10 * (1.0 + phi.detach().abs().max().item() + jac.detach().abs().max().item())
    assert torch.allclose(flow.inverse(phi), x, atol=tol, rtol=0)
    assert torch.allclose(jac, reference_jacobian(flow, x), atol=tol, rtol=1e-10)
    if odd:
        phi_neg, jac_neg = flow(-x)
        assert torch.allclose(phi_neg, -phi, atol=1e-12) and torch.allclose(
            jac_neg, jac, atol=1e-12
        )


# --------------------------------------------------------------------------- training path
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("layers", [1, 2])
@pytest.mark.parametrize("odd", [False, True])
@pytest.mark.parametrize("n", [1, 3])
def test_flow_gradcheck(d: int, layers: int, odd: bool, n: int) -> None:
    """The training path (φ and J as functions of x and every parameter) has the exact gradient
    (float64 gradcheck): on the fast path the one autograd node with the fused backward kernel, on
    the reference path ordinary autograd."""
    flow = randomize_all(
        Flow(d, layers=layers, hidden=8, odd=odd, init="xavier").double(),
        scale=0.8,
        seed=d + 10 * layers + 100 * odd,
    )
    g = torch.Generator().manual_seed(d + 10 * layers + 100 * odd + 1000 * n)
    x = torch.randn(n, d, dtype=torch.float64, generator=g).requires_grad_(True)
    names = [name for names in flow._names for name in names]

    def fn(x: torch.Tensor, *params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for name, p in zip(names, params, strict=True):
            flow._parameters[name] = p
        return flow(x)

    params = [flow._parameters[name].detach().clone().requires_grad_(True) for name in names]
    # fast mode: the numerical and analytical v^T J u for random u, v (torch's fast gradcheck), one
    # directional derivative instead of a column per parameter; a wrong entry of J shows in it.
    assert torch.autograd.gradcheck(fn, (x, *params), fast_mode=True)


@pytest.mark.parametrize("d", [2, 3, 4])
@pytest.mark.parametrize("odd", [False, True])
@pytest.mark.parametrize("n", [1, 4])
def test_training_path_gradients_match_autograd_reference(d: int, odd: bool, n: int) -> None:
    """Gradients of a loss of (φ, J) w.r.t. x and the parameters equal those through the
    reference Jacobian (autograd of ``flow.phi``, create_graph), also at x = 0 with the zero
    biases of a fresh Xavier flow (SELU kink: h = 0 exactly)."""
    for init, x0 in (("identity", False), ("xavier", True)):
        flow = make_flow(d, 2, odd, init, seed=d + 7 * odd)
        x = (
            0.0 * torch.ones(n, d, dtype=torch.float64)
            if x0
            else torch.randn(n, d, dtype=torch.float64)
        )
        params = [x.requires_grad_(True), *flow.parameters()]

        def loss(phi: torch.Tensor, jac: torch.Tensor) -> torch.Tensor:
            return phi.pow(3).sum() + (jac * jac.sin()).sum() + (phi.unsqueeze(-1) * jac).sum()

        got = torch.autograd.grad(loss(*flow(x)), params, allow_unused=True)
        jac_ref = torch.stack(
            [torch.autograd.functional.jacobian(flow.phi, xi, create_graph=True) for xi in x]
        )
        want = torch.autograd.grad(loss(flow.phi(x), jac_ref), params, allow_unused=True)
        for g, w in zip(got, want, strict=True):
            assert (g is None) == (w is None)
            if g is not None:
                assert torch.allclose(g, w, atol=1e-9, rtol=1e-9)


def test_reference_path_is_twice_differentiable(path: str) -> None:
    """The reference supports higher derivatives (e.g. a Hessian-vector product through J)."""
    if path != "reference":
        pytest.skip("the fast path is once differentiable")
    flow = randomize_all(make_flow(3, 1, odd=True, init="xavier"))
    x = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(flow(x)[1].square().sum(), x, create_graph=True)
    (h,) = torch.autograd.grad(g.sum(), x)
    assert torch.isfinite(h).all() and h.abs().max() > 0


# --------------------------------------------------------------------------- fast vs reference
def _results(
    flow: Flow, x: torch.Tensor, w_phi: torch.Tensor, w_jac: torch.Tensor
) -> list[torch.Tensor]:
    """φ and J without autograd, then φ, J and the gradients of a loss w.r.t. x and every
    parameter, in float64."""
    with torch.no_grad():
        nograd = flow(x)
    xg = x.clone().requires_grad_(True)
    phi, jac = flow(xg)
    loss = (w_phi.to(x.dtype) * phi).sum() + (w_jac.to(x.dtype) * jac).sum()
    grads = torch.autograd.grad(loss, [xg, *flow.parameters()])
    return [t.detach().double() for t in (*nograd, phi, jac, *grads)]


def _error(got: torch.Tensor, want: torch.Tensor) -> float:
    return float((got - want).abs().max() / (1.0 + want.abs().max()))


@pytest.mark.parametrize("d", [2, 3, 5])
@pytest.mark.parametrize("odd", [False, True])
@pytest.mark.parametrize("n", [1, 7, 64, 100])
def test_fast_path_matches_the_reference(d: int, odd: bool, n: int) -> None:
    """φ, J and the gradients w.r.t. x and every parameter of the numba path equal the torch
    reference (batches through the row kernel and through the lane kernel, with and without
    autograd): to 1e-10 in float64; in float32 both are within round-off of the float64 values
    (1e-5 of the scale, or a few times the reference's own float32 error)."""
    flow = randomize_all(Flow(d, layers=2, hidden=8, odd=odd, init="xavier"), scale=0.5)
    g = torch.Generator().manual_seed(n)
    x = torch.randn(n, d, generator=g, dtype=torch.float64)
    w_phi = torch.randn(n, d, generator=g, dtype=torch.float64)
    w_jac = torch.randn(n, d, d, generator=g, dtype=torch.float64)
    results = {}
    for dtype in (torch.float64, torch.float32):
        flow = flow.to(dtype)
        for mode in KERNEL_MODES:
            with kernels(mode):
                results[mode, dtype] = _results(flow, x.to(dtype), w_phi, w_jac)
    truth = results["reference", torch.float64]
    for fast, ref in zip(results["numba", torch.float64], truth, strict=True):
        assert fast.shape == ref.shape and _error(fast, ref) <= 1e-10
    for fast, ref, want in zip(
        results["numba", torch.float32], results["reference", torch.float32], truth, strict=True
    ):
        assert _error(fast, want) <= 4 * _error(ref, want) + 1e-5


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_parameter_updates_are_seen_at_once(dtype: torch.dtype) -> None:
    """The kernels read the parameters in place: updates in place (an optimizer step), by
    ``.to``, by ``vector_to_parameters`` and by ``load_state_dict`` all show in the next call."""
    flow = randomize_all(Flow(3, layers=2, hidden=8, odd=True, init="xavier"), scale=0.5).to(dtype)
    x = torch.randn(3, 3, dtype=dtype)

    def check() -> None:
        with torch.no_grad():
            got = flow(x)
            with kernels("reference"):
                want = flow(x)
        for a, b in zip(got, want, strict=True):
            assert close(a, b, 2e-5 if a.dtype == torch.float32 else 1e-10)

    check()
    with torch.no_grad():
        flow.c0_W1.mul_(1.5)
    check()
    flow.double()
    x = x.double()
    check()
    vec = torch.nn.utils.parameters_to_vector(flow.parameters()) * 0.9
    torch.nn.utils.vector_to_parameters(vec, flow.parameters())
    check()
    other = randomize_all(Flow(3, layers=2, hidden=8, odd=True, init="xavier"), seed=7).double()
    flow.load_state_dict(other.state_dict())
    check()
    flow.load_state_dict(randomize_all(other, seed=8).state_dict(), assign=True)
    check()


def test_kernel_switch() -> None:
    """``set_kernels`` selects the path and refuses unknown modes."""
    previous = set_kernels("reference")
    try:
        assert not kernels_enabled()
        set_kernels("numba")
        assert kernels_enabled()
        with pytest.raises(ConfigError, match="unknown"):
            set_kernels("torch.compile")
    finally:
        set_kernels(previous)


@pytest.mark.parametrize("value, enabled", [("reference", False), ("numba", True), ("jit", None)])
def test_kernel_environment_variable(value: str, enabled: bool | None) -> None:
    """``CNFCTL_KERNELS`` selects the path at import (an unknown value is refused there)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "CNFCTL_KERNELS": value}
    code = "from cnfctl.core.flows import kernels_enabled; print(kernels_enabled())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if enabled is None:
        assert out.returncode != 0 and "CNFCTL_KERNELS='jit' is unknown" in out.stderr
    else:
        assert out.returncode == 0 and out.stdout.strip() == str(enabled)

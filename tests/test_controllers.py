"""Controllers (docs/method.md, "Controllers"): distributed == stacked, translation invariance,
linear-consensus limit, Lyapunov decrease along the closed loop, first-order variants, and the
refusals."""

from __future__ import annotations

import pytest
import torch

from cnfctl.config import ConfigError
from cnfctl.core import controllers as C
from cnfctl.core.flows import Flow
from cnfctl.core.graphs import GraphError, adjacency, complete, path, ring, star
from cnfctl.core.graphs import laplacian as lap

K, DAMP = 7.0, 1.3
KINDS = ("constant", "flow")
DT = torch.float64


def flow_of(d: int, odd: bool, layers: int = 2, seed: int = 0) -> Flow:
    """A random float64 flow with all parameters perturbed (biases too)."""
    torch.manual_seed(seed)
    flow = Flow(d, layers=layers, hidden=8, odd=odd, init="xavier").double()
    with torch.no_grad():
        for p in flow.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return flow


def state(batch: tuple[int, ...], n: int, d: int, seed: int = 1) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(*batch, n, d, generator=g, dtype=DT)
    xdot = torch.randn(*batch, n, d, generator=g, dtype=DT)
    return x, xdot


def jac(flow: Flow, point: torch.Tensor) -> torch.Tensor:
    """Reference Jacobian of φ at one point by autograd."""
    return torch.autograd.functional.jacobian(flow.phi, point)


GRAPH_CASES = [("complete", 2), ("complete", 4), ("path", 3), ("ring", 4), ("star", 5)]
TREE_CASES = [("path", 2), ("path", 4), ("star", 4)]


# --------------------------------------------------------------------------- distributed forms
@pytest.mark.parametrize("graph, n", GRAPH_CASES)
@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("kind", KINDS)
def test_cnf_n_per_agent_equals_stacked(graph: str, n: int, normalize: bool, kind: str) -> None:
    d = 3
    flow = flow_of(d, odd=False)
    L = lap(adjacency(graph, n, dtype=DT), normalize=normalize)
    x, xdot = state((4,), n, d)
    u = C.cnf_n(flow, x, xdot, L, K, DAMP, kind)
    assert u.shape == x.shape
    for i in range(n):
        nbrs = [j for j in range(n) if j != i and L[i, j] != 0]
        u_i = C.cnf_n_agent(flow, x[:, i], xdot[:, i], x[:, nbrs], -L[i, nbrs], K, DAMP, kind)
        assert torch.allclose(u_i, u[:, i], atol=1e-10), (i, kind)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("d", [1, 2, 3])
def test_cnf_ti_per_agent_equals_stacked(kind: str, d: int) -> None:
    flow = flow_of(d, odd=True)
    x, xdot = state((5,), 2, d)
    u = C.cnf_ti(flow, x, xdot, K, DAMP, kind)
    for i in range(2):
        u_i = C.cnf_ti_agent(flow, x[:, i], xdot[:, i], x[:, 1 - i], K, DAMP, kind)
        assert torch.allclose(u_i, u[:, i], atol=1e-10), (i, kind)


@pytest.mark.parametrize("graph, n", TREE_CASES + [("ring", 4), ("complete", 4)])
@pytest.mark.parametrize("kind", KINDS)
def test_cnf_ti_tree_per_agent_equals_stacked(graph: str, n: int, kind: str) -> None:
    d = 3
    flow = flow_of(d, odd=True)
    A = adjacency(graph, n, dtype=DT)
    x, xdot = state((3,), n, d)
    u = C.cnf_ti_tree(flow, x, xdot, A, K, DAMP, kind, allow_cycles=True)
    for i in range(n):
        nbrs = [j for j in range(n) if A[i, j]]
        u_i = C.cnf_ti_tree_agent(flow, x[:, i], xdot[:, i], x[:, nbrs], K, DAMP, kind)
        assert torch.allclose(u_i, u[:, i], atol=1e-10), (i, kind)


@pytest.mark.parametrize("kind", KINDS)
def test_cnf_ti_equals_tree_form_on_two_path(kind: str) -> None:
    flow = flow_of(3, odd=True, seed=4)
    x, xdot = state((6,), 2, 3)
    assert torch.allclose(
        C.cnf_ti(flow, x, xdot, K, DAMP, kind),
        C.cnf_ti_tree(flow, x, xdot, path(2, DT), K, DAMP, kind),
        atol=1e-10,
    )


def test_batched_equals_per_sample_and_unbatched() -> None:
    flow = flow_of(3, odd=True)
    L = lap(complete(3, DT))
    x, xdot = state((2, 3), 3, 3)
    for fn in (
        lambda a, b: C.cnf_n(flow, a, b, L, K, DAMP, "flow"),
        lambda a, b: C.cnf_ti_tree(flow, a, b, path(3, DT), K, DAMP, "flow"),
    ):
        u = fn(x, xdot)
        assert u.shape == (2, 3, 3, 3)
        assert torch.allclose(u[1, 2], fn(x[1, 2], xdot[1, 2]), atol=1e-12)
    x2, xdot2 = x[..., :2, :], xdot[..., :2, :]
    u = C.cnf_ti(flow, x2, xdot2, K, DAMP, "flow")
    assert torch.allclose(u[0, 1], C.cnf_ti(flow, x2[0, 1], xdot2[0, 1], K, DAMP, "flow"))


# --------------------------------------------------------------------------- invariances
@pytest.mark.parametrize("kind", KINDS)
def test_cnf_ti_is_translation_invariant(kind: str) -> None:
    flow = flow_of(3, odd=True)
    x, xdot = state((8,), 2, 3)
    shift = 5.0 * torch.randn(8, 1, 3, dtype=DT)
    u = C.cnf_ti(flow, x, xdot, K, DAMP, kind)
    assert torch.allclose(C.cnf_ti(flow, x + shift, xdot, K, DAMP, kind), u, atol=1e-10)
    A = star(4, DT)
    x4, xdot4 = state((8,), 4, 3)
    u4 = C.cnf_ti_tree(flow, x4, xdot4, A, K, DAMP, kind)
    assert torch.allclose(C.cnf_ti_tree(flow, x4 + shift, xdot4, A, K, DAMP, kind), u4, atol=1e-10)


def test_cnf_n_is_not_translation_invariant() -> None:
    torch.manual_seed(0)
    flow = Flow(3, layers=2, hidden=16, init="xavier").double()
    x, xdot = state((8,), 2, 3)
    L = lap(complete(2, DT))
    u = C.cnf_n(flow, x, xdot, L, K, DAMP)
    u_shift = C.cnf_n(flow, x + 2.0, xdot, L, K, DAMP)
    assert (u - u_shift).abs().max() > 1e-2


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("graph, n", GRAPH_CASES)
def test_identity_flow_is_linear_consensus(kind: str, graph: str, n: int) -> None:
    d = 3
    ident = Flow(d, layers=0)
    A = adjacency(graph, n, dtype=DT)
    x, xdot = state((4,), n, d)
    diff = x.unsqueeze(-2) - x.unsqueeze(-3)  # (..., i, j, d) = x_i − x_j
    linear = -K * (A.unsqueeze(-1) * diff).sum(-2) - DAMP * xdot
    assert torch.allclose(C.cnf_n(ident, x, xdot, lap(A), K, DAMP, kind), linear, atol=1e-12)
    if n == 2:
        assert torch.allclose(C.cnf_ti(ident, x, xdot, K, DAMP, kind), linear, atol=1e-12)
    u_tree = C.cnf_ti_tree(ident, x, xdot, A, K, DAMP, kind, allow_cycles=True)
    assert torch.allclose(u_tree, linear, atol=1e-12)


# --------------------------------------------------------------------------- Lyapunov
def _dV_dt(
    V, u: torch.Tensor, x: torch.Tensor, xdot: torch.Tensor, mass: float | torch.Tensor
) -> torch.Tensor:
    """dV/dt = ∂V/∂x · ẋ + ∂V/∂ẋ · ẍ along M ẍ = u, by autograd."""
    X, Xd = x.clone().requires_grad_(True), xdot.clone().requires_grad_(True)
    gx, gv = torch.autograd.grad(V(X, Xd).sum(), (X, Xd))
    m = torch.as_tensor(mass, dtype=DT)
    xddot = u / (m.unsqueeze(-1) if m.dim() else m)
    return (gx * xdot).sum((-1, -2)) + (gv * xddot).sum((-1, -2))


def _dissipation(D: list[torch.Tensor], xdot: torch.Tensor) -> torch.Tensor:
    """−Σ_i ẋ_i^T D'_i ẋ_i for per-agent damping matrices D[i] (batch, d, d)."""
    return -sum(torch.einsum("bi,bij,bj->b", xdot[:, i], D[i], xdot[:, i]) for i in range(len(D)))


def _flow_damping(flow: Flow, points: torch.Tensor) -> torch.Tensor:
    """c J^T J at each point (batch, d) by autograd Jacobians."""
    Js = torch.stack([jac(flow, p) for p in points])
    return DAMP * Js.transpose(-1, -2) @ Js


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("mass", [0.5, "per-agent"])
@pytest.mark.parametrize("graph, n", [("complete", 2), ("ring", 4), ("star", 3)])
def test_cnf_n_lyapunov_decreases(kind: str, mass, graph: str, n: int) -> None:
    d, B = 3, 6
    flow = flow_of(d, odd=False, seed=2)
    mass = torch.linspace(0.2, 1.0, n, dtype=DT) if mass == "per-agent" else mass
    L = lap(adjacency(graph, n, dtype=DT))
    x, xdot = state((B,), n, d, seed=3)
    u = C.cnf_n(flow, x, xdot, L, K, DAMP, kind)
    dV = _dV_dt(lambda a, b: C.V_cnf_n(flow, a, b, L, K, mass), u, x, xdot, mass)
    eye = torch.eye(d, dtype=DT).expand(B, d, d)
    D = [DAMP * eye if kind == "constant" else _flow_damping(flow, x[:, i]) for i in range(n)]
    assert torch.allclose(dV, _dissipation(D, xdot), atol=1e-8)
    assert (dV <= 1e-12).all()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("mass", [2.0, "per-agent"])
def test_cnf_ti_lyapunov_decreases(kind: str, mass) -> None:
    d, B = 3, 6
    flow = flow_of(d, odd=True, seed=5)
    mass = torch.tensor([0.3, 1.7], dtype=DT) if mass == "per-agent" else mass
    x, xdot = state((B,), 2, d, seed=6)
    u = C.cnf_ti(flow, x, xdot, K, DAMP, kind)
    dV = _dV_dt(lambda a, b: C.V_cnf_ti(flow, a, b, K, mass), u, x, xdot, mass)
    eye = torch.eye(d, dtype=DT).expand(B, d, d)
    e = x[:, 0] - x[:, 1]
    D = [DAMP * eye if kind == "constant" else _flow_damping(flow, s * e) for s in (1, -1)]
    assert torch.allclose(dV, _dissipation(D, xdot), atol=1e-8)
    assert (dV <= 1e-12).all()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "graph, n, cycles", [("path", 4, False), ("star", 4, False), ("ring", 4, True)]
)
def test_cnf_ti_tree_lyapunov_decreases(kind: str, graph: str, n: int, cycles: bool) -> None:
    d, B = 2, 5
    flow = flow_of(d, odd=True, seed=7)
    A = adjacency(graph, n, dtype=DT)
    mass = torch.linspace(0.5, 1.5, n, dtype=DT)
    x, xdot = state((B,), n, d, seed=8)
    u = C.cnf_ti_tree(flow, x, xdot, A, K, DAMP, kind, allow_cycles=cycles)
    dV = _dV_dt(
        lambda a, b: C.V_cnf_ti_tree(flow, a, b, A, K, mass, allow_cycles=cycles), u, x, xdot, mass
    )
    eye = torch.eye(d, dtype=DT).expand(B, d, d)
    D = []
    for i in range(n):
        nbrs = [j for j in range(n) if A[i, j]]
        D.append(
            DAMP * eye
            if kind == "constant"
            else torch.stack([_flow_damping(flow, x[:, i] - x[:, j]) for j in nbrs]).mean(0)
        )
    assert torch.allclose(dV, _dissipation(D, xdot), atol=1e-8)
    assert (dV <= 1e-12).all()


def test_potentials_vanish_exactly_at_consensus() -> None:
    flow = flow_of(3, odd=True)
    x = torch.randn(4, 1, 3, dtype=DT).expand(4, 3, 3)
    zero = torch.zeros(4, dtype=DT)
    assert torch.allclose(C.potential_cnf_n(flow, x, lap(complete(3, DT)), K), zero, atol=1e-12)
    assert torch.allclose(C.potential_cnf_ti(flow, x[:, :2], K), zero, atol=1e-12)
    assert torch.allclose(C.potential_cnf_ti_tree(flow, x, path(3, DT), K), zero, atol=1e-12)
    x_apart = x + torch.randn(4, 3, 3, dtype=DT)
    assert (C.potential_cnf_ti_tree(flow, x_apart, path(3, DT), K) > 0).all()


# --------------------------------------------------------------------------- first order
def test_cnf_n_first_order_shapes_phi_dynamics_and_decreases_potential() -> None:
    flow = flow_of(3, odd=False, seed=9)
    L = lap(ring(4, DT))
    x, _ = state((5,), 4, 3, seed=10)
    v = C.cnf_n_first_order(flow, x, L, K)
    phi, J = flow(x)
    Lphi = L @ phi
    # J ẋ_i = −k (Lφ)_i: the flow coordinates follow linear consensus.
    assert torch.allclose((J @ v.unsqueeze(-1)).squeeze(-1), -K * Lphi, atol=1e-9)
    X = x.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(C.potential_cnf_n(flow, X, L, K).sum(), X)
    dP = (grad * v).sum((-1, -2))
    assert torch.allclose(dP, -K * K * Lphi.square().sum((-1, -2)), atol=1e-8)
    P0 = C.potential_cnf_n(flow, x, L, K)
    dt = 1e-4 / v.abs().amax((-1, -2), keepdim=True)  # a short Euler step per sample
    assert (C.potential_cnf_n(flow, x + dt * v, L, K) < P0).all()


def test_cnf_ti_first_order_decays_phi() -> None:
    flow = flow_of(3, odd=True, seed=11)
    x, _ = state((5,), 2, 3, seed=12)
    v = C.cnf_ti_first_order(flow, x, K)
    assert torch.allclose(v[:, 0], -v[:, 1], atol=1e-10)
    phi, J = flow(x[:, 0] - x[:, 1])
    e_dot = v[:, 0] - v[:, 1]
    assert torch.allclose((J @ e_dot.unsqueeze(-1)).squeeze(-1), -2 * K * phi, atol=1e-9)
    P0 = C.potential_cnf_ti(flow, x, K)
    dt = 1e-4 / v.abs().amax((-1, -2), keepdim=True)
    assert (C.potential_cnf_ti(flow, x + dt * v, K) < P0).all()


# --------------------------------------------------------------------------- training path
@pytest.mark.parametrize("law", ["cnf_n", "cnf_ti"])
def test_gradients_reach_every_flow_parameter(law: str) -> None:
    flow = Flow(3, layers=2, hidden=16, odd=law == "cnf_ti", init="xavier")
    x, xdot = torch.randn(64, 2, 3), torch.randn(64, 2, 3)
    if law == "cnf_n":
        u = C.cnf_n(flow, x, xdot, lap(complete(2)), 100.0, 10.0, "flow")
    else:
        u = C.cnf_ti(flow, x, xdot, 100.0, 10.0, "flow")
    u.square().mean().backward()
    for name, p in flow.named_parameters():
        assert p.grad is not None and p.grad.abs().max() > 0, name


# --------------------------------------------------------------------------- refusals
def _bad(call, exc: type[Exception], word: str) -> None:
    with pytest.raises(exc) as err:
        call()
    assert word in str(err.value) and "\n" not in str(err.value)


def test_refusals() -> None:
    odd, plain = flow_of(3, odd=True), flow_of(3, odd=False)
    x2, v2 = state((2,), 2, 3)
    x3, v3 = state((2,), 3, 3)
    x1, v1 = state((2,), 1, 3)
    L2 = lap(complete(2, DT))
    split = torch.zeros(3, 3, dtype=DT)
    split[0, 1] = split[1, 0] = 1.0
    _bad(
        lambda: C.cnf_n(plain, x1, v1, torch.zeros(1, 1, dtype=DT), K, DAMP), ConfigError, "n >= 2"
    )
    _bad(lambda: C.cnf_n(plain, x3, v3, lap(split), K, DAMP), GraphError, "disconnected")
    _bad(lambda: C.cnf_n(plain, x3, v3, L2, K, DAMP), GraphError, "n=3")
    _bad(
        lambda: C.cnf_n(plain, x2, v2, torch.eye(2, dtype=DT), K, DAMP),
        GraphError,
        "rows must sum to 0",
    )
    _bad(lambda: C.cnf_ti(odd, x3, v3, K, DAMP), ConfigError, "cnf_ti_tree")
    _bad(lambda: C.cnf_ti(plain, x2, v2, K, DAMP), ConfigError, "odd=True")
    _bad(lambda: C.cnf_ti_tree(plain, x3, v3, path(3, DT), K, DAMP), ConfigError, "odd")
    _bad(lambda: C.cnf_ti_tree(odd, x3, v3, ring(3, DT), K, DAMP), ConfigError, "allow_cycles")
    _bad(lambda: C.cnf_ti_tree(odd, x3, v3, split, K, DAMP), GraphError, "disconnected")
    _bad(lambda: C.cnf_ti_tree(odd, x3, v3, path(4, DT), K, DAMP), GraphError, "n=3")
    _bad(lambda: C.cnf_ti(odd, x2, v2, K, DAMP, "viscous"), ConfigError, "viscous")
    _bad(lambda: C.cnf_ti(odd, x2, v2, -1.0, DAMP), ConfigError, "stiffness=-1.0")
    _bad(lambda: C.cnf_ti(odd, x2, v2, K, -0.1), ConfigError, "damping=-0.1")
    _bad(lambda: C.cnf_ti(odd, x2, v3[:, :2, :2], K, DAMP), ConfigError, "xdot has shape")
    _bad(lambda: C.cnf_ti(flow_of(2, odd=True), x2, v2, K, DAMP), ConfigError, "flow has d=2")
    _bad(lambda: C.V_cnf_ti(odd, x2, v2, K, torch.ones(3, dtype=DT)), ConfigError, "mass")
    _bad(lambda: C.kinetic_energy(v2, -1.0), ConfigError, "masses must be > 0")
    # A checked Laplacian modified in place is checked again (the per-step cache sees it).
    L3 = lap(path(3, DT))
    C.cnf_n(plain, x3, v3, L3, K, DAMP)
    L3[1, 2] = L3[2, 1] = L3[2, 2] = 0.0  # remove edge (1, 2): agent 2 is cut off
    L3[1, 1] = 1.0
    _bad(lambda: C.cnf_n(plain, x3, v3, L3, K, DAMP), GraphError, "disconnected")
    # The ring runs behind the opt-in (no guarantee), without error.
    C.cnf_ti_tree(odd, x3, v3, ring(3, DT), K, DAMP, allow_cycles=True)

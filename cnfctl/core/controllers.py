"""CNF controllers: CNF-N, CNF-TI, CNF-TI on trees, their Lyapunov functions, their first-order
(kinematic) variants and their per-agent (distributed) forms (docs/method.md, "Controllers":
the equations C0-C4 cited below).

Shapes: ``x``, ``xdot`` are ``(..., n, d)`` (any leading batch dimensions, agent axis ``-2``); every
controller returns the command ``u`` of the same shape. Gravity is **not** included (the dual-arm
environment compensates it, docs/environment.md, "Torque law"): add ``g_i(x_i)`` yourself for
uncompensated dynamics.

Gains convention (shared by the whole project). ``stiffness`` ``k`` and ``damping`` ``c`` are
scalars chosen so that with an identity flow (``Flow(d, layers=0)``) **every** controller is plain
linear consensus

    u_i = −k Σ_j a_ij (x_i − x_j) − c ẋ_i,

for CNF-N on the unnormalized Laplacian and for CNF-TI (n = 2: ``u_i = −k (x_i − x_j) − c ẋ_i``).
Precisely, with the damping ``D'`` below:

- CNF-N (Theorem 1, C1):  ``u = −D' ẋ − k J̄(x)^T (L ⊗ I_d) φ̄(x)``,
  ``V = (k/2) φ̄^T (L ⊗ I_d) φ̄ + ½ ẋ^T M ẋ``. (``stiffness`` is the gain applied once; the
  reference prototype applies its K twice, i.e. its K corresponds to ``stiffness = K²``.)
- CNF-TI (Theorem 2, n = 2, S = (k/2) I):
  ``u_i = −D' ẋ_i − J(e_i)^T S φ(e_i) + J(−e_i)^T S φ(−e_i)``, ``e_i = x_i − x_{−i}``,
  ``V = ½ Σ_i φ(e_i)^T S φ(e_i) + ½ ẋ^T M ẋ``. The odd flow it requires has φ(−e) = −φ(e) and
  J(−e) = J(e), so ``u_i = −D' ẋ_i ∓ k J(e)^T φ(e)`` with ``e = x_0 − x_1``: the stacked form
  evaluates the flow once per sample (the per-agent form evaluates the literal formula).
- CNF-TI on a tree (n >= 2, beyond the paper):
  ``V = (k/2) Σ_{(i,j) ∈ E} |φ(x_i − x_j)|² + ½ ẋ^T M ẋ`` and
  ``u_i = −D' ẋ_i − ∂V/∂x_i = −D' ẋ_i − k Σ_{j ∈ N_i} J(x_i − x_j)^T φ(x_i − x_j)``.

Damping ``damping_kind``: ``"constant"`` is ``D' = c I``; ``"flow"`` is the flow-shaped
``D' = J^T (c I) J`` evaluated where φ is evaluated: at ``x_i`` for CNF-N, at ``e_i`` for CNF-TI
and, for trees, averaged over the edges incident to agent i,
``D'_i = (c / deg_i) Σ_{j ∈ N_i} J(x_i − x_j)^T J(x_i − x_j)`` (on the 2-path this is CNF-TI's).
Both keep ``V̇ = −ẋ^T D' ẋ <= 0`` along ``M ẍ = u`` (the tests check it with autograd).
A configuration's gains and damping kind are checked, without torch, by
:func:`cnfctl.core.controller_settings.check_settings`.

CNF-TI needs an odd flow (``Flow(..., odd=True)``; or the identity): a ConfigError otherwise,
because Theorem 2's equilibrium argument needs φ(0) = 0 and φ(−e) = −φ(e). Graphs must be
connected (GraphError otherwise). CNF-TI on a graph with cycles is refused unless
``allow_cycles=True``: then V still decreases, but consensus is **not proven** (the edge
differences are dependent and V may have non-consensus critical points).

The per-agent forms (``*_agent``) compute agent i's command from ``x_i``, ``ẋ_i`` and its
neighbours' ``x_j`` only (every agent knows φ): the distributed execution (docs/method.md,
"Controllers").

Example (two agents in the plane, identity flow = linear consensus):

>>> import torch
>>> from cnfctl.core.flows import Flow
>>> x = torch.tensor([[1.0, 0.0], [0.0, 0.0]]); v = torch.tensor([[0.0, 0.0], [0.0, 2.0]])
>>> cnf_ti(Flow(2, layers=0), x, v, stiffness=10.0, damping=1.0) + 0.0
tensor([[-10.,   0.],
        [ 10.,  -2.]])
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from cnfctl.core.controller_settings import DAMPING_KINDS
from cnfctl.core.graphs import check_connected, edges, is_tree, validate_adjacency
from cnfctl.errors import ConfigError, GraphError

__all__ = [
    "DAMPING_KINDS",
    "V_cnf_n",
    "V_cnf_ti",
    "V_cnf_ti_tree",
    "cnf_n",
    "cnf_n_agent",
    "cnf_n_first_order",
    "cnf_ti",
    "cnf_ti_agent",
    "cnf_ti_first_order",
    "cnf_ti_tree",
    "cnf_ti_tree_agent",
    "kinetic_energy",
    "potential_cnf_n",
    "potential_cnf_ti",
    "potential_cnf_ti_tree",
]

_matmul = torch.matmul
_bmm = torch.bmm
_addcmul = torch.addcmul
_add = torch.add


# --------------------------------------------------------------------------- validation
def _check_gains(stiffness: Any, damping: Any, damping_kind: str) -> None:
    if damping_kind not in DAMPING_KINDS:
        raise ConfigError(
            f"damping_kind='{damping_kind}' is unknown; allowed: {', '.join(DAMPING_KINDS)}"
        )
    if isinstance(stiffness, int | float) and not stiffness > 0:
        raise ConfigError(f"stiffness={stiffness!r} must be > 0")
    if isinstance(damping, int | float) and not damping >= 0:
        raise ConfigError(f"damping={damping!r} must be >= 0")


def _check_state(flow: Any, x: Tensor, xdot: Tensor | None) -> tuple[int, int]:
    if x.dim() < 2:
        raise ConfigError(f"x must have shape (..., n, d), got {tuple(x.shape)}")
    n, d = x.shape[-2], x.shape[-1]
    if n < 2:
        raise ConfigError(f"consensus needs n >= 2 agents, got n={n} (x.shape={tuple(x.shape)})")
    fd = getattr(flow, "d", d)
    if fd != d:
        raise ConfigError(f"x has d={d} per agent but the flow has d={fd}")
    if xdot is not None and xdot.shape != x.shape:
        raise ConfigError(f"xdot has shape {tuple(xdot.shape)} but x has {tuple(x.shape)}")
    return n, d


def _require_odd(flow: Any, name: str) -> None:
    if not (getattr(flow, "odd", False) or getattr(flow, "layers", None) == 0):
        raise ConfigError(
            f"{name} needs an odd flow (phi(0) = 0, phi(-x) = -phi(x)): build it "
            "with Flow(..., odd=True), or use layers=0 (identity)"
        )


# Validated graph data, cached by content (the controllers run once per control step).
_CACHE: dict[tuple, Any] = {}
_CACHE_MAX = 256


def _key(M: Tensor, *extra: Any) -> tuple:
    return (tuple(M.shape), tuple(M.reshape(-1).tolist()), *extra)


def _remember(key: tuple, value: Any) -> Any:
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.clear()
    _CACHE[key] = value
    return value


_LAST_L: list[Any] = [None, -1, None]  # (L, L._version, (n, dtype, device)) of the last check


def _laplacian(L: Tensor, n: int, like: Tensor) -> Tensor:
    """``L`` checked as the Laplacian of a connected (possibly weighted) graph on ``n`` agents, in
    the dtype and device of ``like``. Checks are cached by content (private copies); the tensor
    checked last is recognised by identity and version (the per-control-step fast path)."""
    last = _LAST_L
    if L is last[0] and L._version == last[1] and last[2] == (n, like.dtype, like.device):
        return L
    L = torch.as_tensor(L)
    key = _key(L, "L", n, like.dtype, like.device)
    hit = _CACHE.get(key)
    if hit is None:
        _check_laplacian(L, n)
        hit = _remember(key, L.to(dtype=like.dtype, device=like.device, copy=True))
    if L.dtype == like.dtype and L.device == like.device:
        last[:] = [L, L._version, (n, like.dtype, like.device)]
        return L
    return hit


def _check_laplacian(L: Tensor, n: int) -> None:
    if L.shape != (n, n):
        raise GraphError(f"Laplacian has shape {tuple(L.shape)} but there are n={n} agents")
    Ld = L.double()
    off = Ld - torch.diag(Ld.diagonal())
    if not torch.allclose(Ld, Ld.T) or bool((off > 0).any()):
        raise GraphError("L must be a graph Laplacian: symmetric with off-diagonal entries <= 0")
    if not torch.allclose(Ld.sum(1), torch.zeros(n, dtype=torch.float64), atol=1e-9):
        raise GraphError(f"L must be a graph Laplacian: rows must sum to 0, got {Ld.sum(1)}")
    check_connected((off < 0).double())


def _tree(A: Tensor, n: int, allow_cycles: bool, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """For CNF-TI on a graph: (B, S, w) with the oriented incidence B (n, E), the half-edge
    scatter S (n, 2E) (half-edge h = (edge h mod E, first/second end)) and its weights
    w (2E, 1): ``1 / deg`` of the half-edge's agent."""
    key = _key(torch.as_tensor(A), "A", n, allow_cycles, like.dtype, like.device)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    A = validate_adjacency(A, torch.float64)
    if A.shape[0] != n:
        raise GraphError(f"adjacency has {A.shape[0]} agents but x has n={n}")
    check_connected(A)
    if not allow_cycles and not is_tree(A):
        raise ConfigError(
            f"cnf_ti_tree needs a tree ({n} agents, {n - 1} edges), this graph has "
            f"{int(A.sum().item()) // 2} edges (cycles); pass allow_cycles=True to "
            "run it anyway, without a consensus guarantee"
        )
    E = edges(A)
    B = torch.zeros(n, len(E), dtype=torch.float64)
    S = torch.zeros(n, 2 * len(E), dtype=torch.float64)
    for e, (i, j) in enumerate(E):
        B[i, e], B[j, e] = 1.0, -1.0
        S[i, e], S[j, len(E) + e] = 1.0, 1.0
    deg = A.sum(1)
    w = (1.0 / (S.T @ deg)).unsqueeze(-1)
    out = tuple(t.to(dtype=like.dtype, device=like.device) for t in (B, S, w))
    return _remember(key, out)


_SIGNS: dict[tuple, Tensor] = {}


_CONSTS: dict[tuple, Tensor] = {}


def _const(value: float | Tensor, like: Tensor) -> Tensor:
    """A gain as a 0-d tensor of ``like``'s dtype/device (cached: a Python number would be
    wrapped into a new tensor by every multiplication)."""
    if isinstance(value, Tensor):
        return value
    key = (value, like.dtype, like.device)
    t = _CONSTS.get(key)
    if t is None:
        if len(_CONSTS) >= _CACHE_MAX:
            _CONSTS.clear()
        t = _CONSTS[key] = torch.tensor(value, dtype=like.dtype, device=like.device)
    return t


def _signs(like: Tensor) -> Tensor:
    """The column (+1, −1) as (2, 1), in the dtype/device of ``like``."""
    key = (like.dtype, like.device)
    s = _SIGNS.get(key)
    if s is None:
        s = _SIGNS[key] = torch.tensor([[1.0], [-1.0]], dtype=like.dtype, device=like.device)
    return s


def _axpy(y: Tensor, a: float | Tensor, x: Tensor) -> Tensor:
    """``y + a x`` (one kernel for a Python-number ``a``)."""
    return _add(y, x, alpha=a) if isinstance(a, int | float) else y + a * x


def _jt_v(jac: Tensor, v: Tensor) -> Tensor:
    """J^T v for jac (..., d, d) and v (..., d)."""
    if jac.dim() == 3:
        return _bmm(v.unsqueeze(1), jac).squeeze(1)
    return _matmul(v.unsqueeze(-2), jac).squeeze(-2)


def _j_v(jac: Tensor, v: Tensor) -> Tensor:
    """J v for jac (..., d, d) and v (..., d)."""
    if jac.dim() == 3:
        return _bmm(jac, v.unsqueeze(2)).squeeze(2)
    return _matmul(jac, v.unsqueeze(-1)).squeeze(-1)


def _mm(a: Tensor, b: Tensor) -> Tensor:
    """Batched a @ b (bmm for 3-D operands: less overhead than matmul)."""
    return _bmm(a, b) if a.dim() == 3 and b.dim() == 3 else _matmul(a, b)


# --------------------------------------------------------------------------- CNF-N
def cnf_n(
    flow: Any,
    x: Tensor,
    xdot: Tensor,
    L: Tensor,
    stiffness: float | Tensor,
    damping: float | Tensor,
    damping_kind: str = "constant",
) -> Tensor:
    """CNF-N (Theorem 1, C1): ``u = −D' ẋ − k J̄(x)^T (L ⊗ I_d) φ̄(x)`` for any connected
    graph with Laplacian ``L`` (n × n, possibly normalized/weighted). The flow is evaluated once
    on all agents stacked; ``D' = c I`` or ``c J(x_i)^T J(x_i)``."""
    n, _ = _check_state(flow, x, xdot)
    _check_gains(stiffness, damping, damping_kind)
    L = _laplacian(L, n, x)
    d = x.shape[-1]
    phi, jac = flow(x.reshape(-1, d))  # all agents at once: (N, d), (N, d, d)
    phi = phi.view(x.shape)
    if phi.dim() == 3:  # (L ⊗ I) φ̄, agent-wise
        Lphi = _bmm(L.expand(phi.shape[0], n, n), phi).view(-1, d)
    else:
        Lphi = _matmul(L, phi).reshape(-1, d)
    if damping_kind == "constant":
        return _axpy(_jt_v(jac, Lphi).view(x.shape) * _const(-stiffness, x), -damping, xdot)
    w = _axpy(Lphi * _const(stiffness, x), damping, _j_v(jac, xdot.reshape(-1, d)))
    return -_jt_v(jac, w).view(x.shape)


def cnf_n_agent(
    flow: Any,
    x_i: Tensor,
    xdot_i: Tensor,
    x_neighbors: Tensor,
    weights: Tensor | list[float],
    stiffness: float | Tensor,
    damping: float | Tensor,
    damping_kind: str = "constant",
) -> Tensor:
    """Agent i's CNF-N command from its own ``x_i``, ``xdot_i`` (..., d) and its neighbours'
    positions ``x_neighbors`` (..., m, d) with edge weights ``a_ij`` ``weights`` (m,) (for a
    Laplacian L: ``a_ij = −L_ij``): ``u_i = −D'_i ẋ_i − k J(x_i)^T Σ_j a_ij (φ(x_i) − φ(x_j))``."""
    _check_gains(stiffness, damping, damping_kind)
    w = torch.as_tensor(weights, dtype=x_i.dtype, device=x_i.device)
    phi, jac = flow(torch.cat([x_i.unsqueeze(-2), x_neighbors], -2))
    phi_i, jac_i = phi[..., 0, :], jac[..., 0, :, :]
    v = stiffness * (w.unsqueeze(-1) * (phi_i.unsqueeze(-2) - phi[..., 1:, :])).sum(-2)
    if damping_kind == "flow":
        v = v + damping * _j_v(jac_i, xdot_i)
        return -_jt_v(jac_i, v)
    return -_jt_v(jac_i, v) - damping * xdot_i


def potential_cnf_n(flow: Any, x: Tensor, L: Tensor, stiffness: float | Tensor) -> Tensor:
    """``(k/2) φ̄^T (L ⊗ I_d) φ̄`` (Theorem 1, C1), shape (...)."""
    n, _ = _check_state(flow, x, None)
    L = _laplacian(L, n, x)
    phi = flow.phi(x) if hasattr(flow, "phi") else flow(x)[0]
    return 0.5 * stiffness * (phi * _matmul(L, phi)).sum((-1, -2))


def V_cnf_n(
    flow: Any, x: Tensor, xdot: Tensor, L: Tensor, stiffness: float | Tensor, mass: float | Tensor
) -> Tensor:
    """Lyapunov function of CNF-N: ``(k/2) φ̄^T (L ⊗ I) φ̄ + ½ ẋ^T M ẋ`` (C1)."""
    return potential_cnf_n(flow, x, L, stiffness) + kinetic_energy(xdot, mass)


def cnf_n_first_order(flow: Any, x: Tensor, L: Tensor, stiffness: float | Tensor) -> Tensor:
    """Kinematic CNF-N (C4): ``ẋ_i = −k J(x_i)^{-1} ((L ⊗ I) φ̄)_i`` by a linear solve. Then
    ``d/dt φ̄ = −k (L ⊗ I) φ̄`` (linear consensus in φ-space) and the potential decreases."""
    n, _ = _check_state(flow, x, None)
    L = _laplacian(L, n, x)
    phi, jac = flow(x)
    return -stiffness * torch.linalg.solve(jac, _matmul(L, phi).unsqueeze(-1)).squeeze(-1)


# --------------------------------------------------------------------------- CNF-TI (n = 2)
def _check_two(n: int, name: str) -> None:
    if n != 2:
        raise ConfigError(
            f"{name} is Theorem 2 for n = 2 agents, got n={n}; use cnf_ti_tree "
            "for n >= 2 agents on a tree graph"
        )


def cnf_ti(
    flow: Any,
    x: Tensor,
    xdot: Tensor,
    stiffness: float | Tensor,
    damping: float | Tensor,
    damping_kind: str = "constant",
) -> Tensor:
    """CNF-TI (Theorem 2, C2), n = 2, odd φ, S = (k/2) I:
    ``u_i = −D' ẋ_i − J(e_i)^T S φ(e_i) + J(−e_i)^T S φ(−e_i)``, ``e_i = x_i − x_{−i}``.

    Depends on ``x_0 − x_1`` only (translation invariant). Uses the odd-flow identities
    φ(−e) = −φ(e), J(−e) = J(e) to evaluate the flow once, at ``e = x_0 − x_1``:
    ``u_0 = −D' ẋ_0 − k J(e)^T φ(e)``, ``u_1 = −D' ẋ_1 + k J(e)^T φ(e)``, ``D' = c J(e)^T J(e)``
    for flow damping."""
    n, _ = _check_state(flow, x, xdot)
    _check_two(n, "cnf_ti")
    _require_odd(flow, "cnf_ti")
    _check_gains(stiffness, damping, damping_kind)
    x0, x1 = x.unbind(-2)
    phi, jac = flow(x0 - x1)  # (..., d), (..., d, d)
    if damping_kind == "constant":
        # u = ∓k J^T φ − c ẋ: rows (−, +) of k J^T φ (kept as a (..., 1, d) row).
        return _addcmul(
            xdot * _const(-damping, x), _mm(phi.unsqueeze(-2), jac), _signs(x), value=-stiffness
        )
    # u_i = −J^T (c J ẋ_i ± k φ)
    w = _addcmul(
        _mm(xdot, jac.mT) * _const(damping, x), phi.unsqueeze(-2), _signs(x), value=stiffness
    )
    return -_mm(w, jac)


def cnf_ti_agent(
    flow: Any,
    x_i: Tensor,
    xdot_i: Tensor,
    x_other: Tensor,
    stiffness: float | Tensor,
    damping: float | Tensor,
    damping_kind: str = "constant",
) -> Tensor:
    """Agent i's CNF-TI command from ``x_i``, ``xdot_i`` and the other agent's ``x_other`` (..., d):
    the literal Theorem 2 formula, evaluating the flow at ``e_i`` and ``−e_i``."""
    _require_odd(flow, "cnf_ti_agent")
    _check_gains(stiffness, damping, damping_kind)
    e = x_i - x_other
    phi, jac = flow(torch.stack([e, -e], -2))
    force = (
        0.5
        * stiffness
        * (_jt_v(jac[..., 0, :, :], phi[..., 0, :]) - _jt_v(jac[..., 1, :, :], phi[..., 1, :]))
    )
    if damping_kind == "flow":
        j = jac[..., 0, :, :]
        return -force - damping * _jt_v(j, _j_v(j, xdot_i))
    return -force - damping * xdot_i


def potential_cnf_ti(flow: Any, x: Tensor, stiffness: float | Tensor) -> Tensor:
    """``½ Σ_i φ(e_i)^T S φ(e_i)`` with ``S = (k/2) I`` (Theorem 2, C2), shape (...)."""
    n, _ = _check_state(flow, x, None)
    _check_two(n, "potential_cnf_ti")
    x0, x1 = x.unbind(-2)
    e = torch.stack([x0 - x1, x1 - x0], -2)
    phi = flow.phi(e) if hasattr(flow, "phi") else flow(e)[0]
    return 0.25 * stiffness * phi.square().sum((-1, -2))


def V_cnf_ti(
    flow: Any, x: Tensor, xdot: Tensor, stiffness: float | Tensor, mass: float | Tensor
) -> Tensor:
    """Lyapunov function of CNF-TI: ``½ Σ_i φ(e_i)^T S φ(e_i) + ½ ẋ^T M ẋ``, ``S = (k/2) I``."""
    return potential_cnf_ti(flow, x, stiffness) + kinetic_energy(xdot, mass)


def cnf_ti_first_order(flow: Any, x: Tensor, stiffness: float | Tensor) -> Tensor:
    """Kinematic CNF-TI (C4), n = 2: ``ẋ_i = −k J(e_i)^{-1} φ(e_i)`` by a linear solve.
    With an odd flow ``d/dt φ(e) = −2k φ(e)``: φ(e), hence e, decays exponentially."""
    n, _ = _check_state(flow, x, None)
    _check_two(n, "cnf_ti_first_order")
    _require_odd(flow, "cnf_ti_first_order")
    x0, x1 = x.unbind(-2)
    phi, jac = flow(torch.stack([x0 - x1, x1 - x0], -2))
    return -stiffness * torch.linalg.solve(jac, phi.unsqueeze(-1)).squeeze(-1)


# --------------------------------------------------------------------------- CNF-TI on trees
def cnf_ti_tree(
    flow: Any,
    x: Tensor,
    xdot: Tensor,
    A: Tensor,
    stiffness: float | Tensor,
    damping: float | Tensor,
    damping_kind: str = "constant",
    allow_cycles: bool = False,
) -> Tensor:
    """CNF-TI on a tree (C3, n >= 2): ``u_i = −D'_i ẋ_i − k Σ_{j ∈ N_i} J(x_i − x_j)^T
    φ(x_i − x_j)``, the gradient of ``V = (k/2) Σ_{(i,j) ∈ E} |φ(x_i − x_j)|²`` (odd φ).

    ``A`` is the adjacency; the flow is evaluated once per edge (i < j). Flow damping averages
    ``c J^T J`` over the edges incident to agent i. A graph with cycles raises a ConfigError
    unless ``allow_cycles=True``: V̇ <= 0 still holds but consensus is not proven."""
    n, _ = _check_state(flow, x, xdot)
    _require_odd(flow, "cnf_ti_tree")
    _check_gains(stiffness, damping, damping_kind)
    B, S, w = _tree(A, n, allow_cycles, x)
    phi, jac = flow(_matmul(B.T, x))  # edges e = (i, j): φ(x_i − x_j)
    if damping_kind == "constant":
        return -stiffness * _matmul(B, _jt_v(jac, phi)) - damping * xdot
    # Half-edges h = (e, end): agent a(h), sign +1 (first end) or −1 (second end).
    jac_h = torch.cat([jac, jac], -3)
    v_h = torch.cat([phi, -phi], -2) * stiffness + _j_v(jac_h, _matmul(S.T, xdot)) * (damping * w)
    return -_matmul(S, _jt_v(jac_h, v_h))


def cnf_ti_tree_agent(
    flow: Any,
    x_i: Tensor,
    xdot_i: Tensor,
    x_neighbors: Tensor,
    stiffness: float | Tensor,
    damping: float | Tensor,
    damping_kind: str = "constant",
) -> Tensor:
    """Agent i's CNF-TI-tree command from ``x_i``, ``xdot_i`` (..., d) and its neighbours'
    ``x_neighbors`` (..., m, d): ``−k Σ_j J(x_i − x_j)^T φ(x_i − x_j) − D'_i ẋ_i``."""
    _require_odd(flow, "cnf_ti_tree_agent")
    _check_gains(stiffness, damping, damping_kind)
    phi, jac = flow(x_i.unsqueeze(-2) - x_neighbors)  # (..., m, d), (..., m, d, d)
    force = stiffness * _jt_v(jac, phi).sum(-2)
    if damping_kind == "flow":
        jv = _j_v(jac, xdot_i.unsqueeze(-2).expand_as(phi))
        return -force - damping * _jt_v(jac, jv).mean(-2)
    return -force - damping * xdot_i


def potential_cnf_ti_tree(
    flow: Any, x: Tensor, A: Tensor, stiffness: float | Tensor, allow_cycles: bool = False
) -> Tensor:
    """``(k/2) Σ_{(i,j) ∈ E} |φ(x_i − x_j)|²``, shape (...)."""
    n, _ = _check_state(flow, x, None)
    B, _, _ = _tree(A, n, allow_cycles, x)
    e = _matmul(B.T, x)
    phi = flow.phi(e) if hasattr(flow, "phi") else flow(e)[0]
    return 0.5 * stiffness * phi.square().sum((-1, -2))


def V_cnf_ti_tree(
    flow: Any,
    x: Tensor,
    xdot: Tensor,
    A: Tensor,
    stiffness: float | Tensor,
    mass: float | Tensor,
    allow_cycles: bool = False,
) -> Tensor:
    """Lyapunov function of CNF-TI on a tree: ``(k/2) Σ_E |φ(x_i − x_j)|² + ½ ẋ^T M ẋ``."""
    return potential_cnf_ti_tree(flow, x, A, stiffness, allow_cycles) + kinetic_energy(xdot, mass)


# --------------------------------------------------------------------------- energy
def kinetic_energy(xdot: Tensor, mass: float | Tensor) -> Tensor:
    """``½ Σ_i m_i |ẋ_i|²`` for ``xdot`` (..., n, d) and a scalar mass or per-agent masses
    (n,) (broadcastable to (..., n)); shape (...)."""
    m = torch.as_tensor(mass, dtype=xdot.dtype, device=xdot.device)
    if m.dim() > 0 and m.shape[-1] != xdot.shape[-2]:
        raise ConfigError(
            f"mass has shape {tuple(m.shape)}; expected a scalar or one mass per "
            f"agent (n={xdot.shape[-2]})"
        )
    if bool((m <= 0).any()):
        raise ConfigError(f"masses must be > 0, got {m.tolist()}")
    return 0.5 * (m * xdot.square().sum(-1)).sum(-1)

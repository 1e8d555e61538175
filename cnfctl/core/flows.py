"""The flow φ: a RealNVP diffeomorphism of R^d with its exact Jacobian (docs/method.md, The flow).

``Flow(d, layers, ...)`` is ``φ = φ_K ∘ … ∘ φ_1``; each of the ``layers`` layers is a pair of affine
couplings (the second swaps the roles of the two blocks), so every coordinate is transformed:

    z_b' = z_b ⊙ exp(s(z_a)) + t(z_a),    z_a' = z_a

with ``z_a`` the first ``floor(d/2)`` coordinates and ``z_b`` the rest (then swapped). ``s`` and
``t`` are MLPs with two hidden layers of width ``hidden`` and SELU activations. The log-scale is
bounded smoothly, ``s = b · tanh(raw / b)`` with ``b = scale_bound``: ``|s| <= b`` and
``exp(s) <= exp(b)`` whatever the weights, so large weights saturate the ``tanh`` instead of
producing ``inf``.

Jacobian. ``flow(x)`` returns ``(phi, jac)`` in one batched pass, ``jac[..., i, j] = ∂φ_i/∂x_j``
exact. It is carried analytically through the couplings: the conditioner networks' local
Jacobians ``∂raw/∂z_a``, ``∂t/∂z_a`` by forward tangents (one per conditioner input, through
``Linear -> W`` and ``SELU -> SELU'``), then per coupling

    ∂(z_a', z_b')/∂(z_a, z_b) = [[I, 0], [C, diag(exp(s))]],
    C = diag(z_b ⊙ exp(s) ⊙ (1 − tanh²)) ∂raw/∂z_a + ∂t/∂z_a,

multiplied into the running Jacobian. ``phi`` and ``jac`` back-propagate to the parameters and to
``x`` (PPO does).

Odd (antipodal-equivariant) variant, ``odd=True`` (needed by CNF-TI): every coupling uses
``s̃(z) = s(z) + s(−z)`` (even) and ``t̃(z) = t(z) − t(−z)`` (odd), hence ``φ(−x) = −φ(x)``,
``φ(0) = 0`` and ``J(−x) = J(x)``, with the same parameters. The last-layer bias of ``t`` would
cancel in ``t̃``, so for ``d >= 2`` the output layers of the odd flow's networks have no bias
(a constant offset of ``s̃`` is still representable through the hidden biases): every parameter
influences φ.

Two implementations of the couplings, the same numbers to float round-off:

- the **reference** (:meth:`Flow._couplings`): eager torch ops written next to the equations above,
  differentiable by ordinary autograd (any order);
- the **fast path**, numba kernels (:mod:`cnfctl.core.flow_kernels`): without autograd, φ and J for
  a batch (the control loop: row by row up to 6 rows, by chunks of rows above); with autograd, one
  :class:`torch.autograd.Function`: a forward kernel that records a tape, and a backward kernel
  that runs the couplings in reverse on it, giving the gradients w.r.t. every parameter and ``x``.
  Once differentiable. Used for CPU float32/float64 inputs of flows with ``d >= 2``; the
  parameters are views of one flat buffer that the kernels read in place. The first call of a
  process compiles the kernels (tens of seconds, see :mod:`cnfctl.core.flow_kernels`) unless numba's
  cache has them.

The fast path is on by default; :func:`set_kernels` (``"numba"`` | ``"reference"``) or the
environment variable ``CNFCTL_KERNELS=reference`` force the reference (for example for second
derivatives). ``d = 1`` and ``layers = 0`` are closed forms in torch on both paths.

``d = 1``: there is no second block to condition on, so each coupling's conditioner is evaluated
on the constant input ``1``: ``s`` and ``t`` are learned constants and ``φ(x) = a·x + b``
(``a > 0``) is an affine diffeomorphism. With ``odd=True`` the ``t`` networks are not created and
``φ(x) = a·x``: odd, ``φ(0) = 0``, exactly invertible.

Initialization: ``init="identity"`` zeroes the last linear layer of every ``s`` and ``t`` (φ = id
at init, still trainable: the first gradient step moves those layers, then all others);
``init="xavier"`` uses Xavier-uniform weights everywhere (a random diffeomorphism). Biases start at
zero in both.

Storage: the ``s`` and ``t`` MLPs of one coupling are stored stacked along a leading "network"
dimension (index 0 = ``s``, 1 = ``t``), parameters ``c{k}_W1 … c{k}_b3`` for coupling ``k`` with
weights laid out (in, out).

Example:

>>> import torch
>>> flow = Flow(3, layers=2, hidden=16, odd=True, init="xavier")
>>> x = torch.randn(5, 3)
>>> phi, jac = flow(x)
>>> phi.shape, jac.shape
(torch.Size([5, 3]), torch.Size([5, 3, 3]))
>>> bool(torch.allclose(flow.inverse(phi), x, atol=1e-5))
True
>>> bool(torch.allclose(flow.phi(-x), -phi, atol=1e-6))
True
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from cnfctl.errors import ConfigError

__all__ = ["KERNEL_MODES", "Flow", "kernels", "kernels_enabled", "set_kernels"]

_SELU_ALPHA = 1.6732632423543772848170429916717
_SELU_SCALE = 1.0507009873554804934193349852946
_INITS = ("identity", "xavier")
_MAX_SCALE_BOUND = 80.0  # exp(80) ~ 5.5e34 < float32 max ~ 3.4e38
# Coupling parameter names, in the order of the flat layout (cnfctl.flow_kernels).
_PARAM_NAMES = ("W1", "b1", "W2", "b2", "W3", "b3")

# --------------------------------------------------------------------------- path switch
#: Values of :func:`set_kernels` and of the environment variable ``CNFCTL_KERNELS``.
KERNEL_MODES = ("numba", "reference")
_MODE = [os.environ.get("CNFCTL_KERNELS", "numba")]
if _MODE[0] not in KERNEL_MODES:
    raise ConfigError(f"CNFCTL_KERNELS={_MODE[0]!r} is unknown; allowed: {', '.join(KERNEL_MODES)}")


def set_kernels(mode: str) -> str:
    """Select the fast path (``"numba"``) or the torch reference (``"reference"``) for every flow
    (and :class:`cnfctl.learners.search.population.PopulationMean`); returns the previous mode."""
    if mode not in KERNEL_MODES:
        raise ConfigError(f"kernel mode {mode!r} is unknown; allowed: {', '.join(KERNEL_MODES)}")
    previous, _MODE[0] = _MODE[0], mode
    return previous


def kernels_enabled() -> bool:
    """Whether the numba fast path is selected (see :func:`set_kernels`)."""
    return _MODE[0] == "numba"


@contextmanager
def kernels(mode: str) -> Iterator[None]:
    """``with kernels("reference"): ...`` runs the block on the given path."""
    previous = set_kernels(mode)
    try:
        yield
    finally:
        set_kernels(previous)


# --------------------------------------------------------------------------- reference
def _dselu(h: Tensor) -> Tensor:
    """SELU'(h): ``λ`` for h > 0, ``λα exp(h)`` for h <= 0, with SELU''(0) = 0 as in torch's double
    backward of ``selu`` (the inner ``where`` makes the kink's derivative zero)."""
    neg = torch.where(h < 0, h, torch.zeros_like(h))
    return torch.where(h > 0, _SELU_SCALE, (_SELU_ALPHA * _SELU_SCALE) * torch.exp(neg))


def _mlp(
    c: Tensor, W1: Tensor, b1: Tensor, W2: Tensor, b2: Tensor, W3: Tensor, b3: Tensor | None
) -> Tensor:
    """The stacked (s, t) networks ``W3^T SELU(W2^T SELU(W1^T c + b1) + b2) + b3`` at ``c``
    (n_nets, m, dc): outputs (n_nets, m, do)."""
    a2 = torch.selu(torch.baddbmm(b2, torch.selu(torch.baddbmm(b1, c, W1)), W2))
    return a2 @ W3 if b3 is None else torch.baddbmm(b3, a2, W3)


def _mlp_and_jacobian(
    c: Tensor, W1: Tensor, b1: Tensor, W2: Tensor, b2: Tensor, W3: Tensor, b3: Tensor | None
) -> tuple[Tensor, Tensor]:
    """:func:`_mlp` and its Jacobian w.r.t. ``c`` by forward tangents, one per input ``q``:
    ``T1_q = SELU'(h1) ⊙ W1[q]``, ``T2_q = SELU'(h2) ⊙ (W2^T T1_q)``,
    ``M[.., o, q] = (W3^T T2_q)_o``.
    Returns ``out`` (n_nets, m, do) and ``M`` (n_nets, m, do, dc)."""
    h1 = torch.baddbmm(b1, c, W1)  # (n_nets, m, h)
    h2 = torch.baddbmm(b2, torch.selu(h1), W2)
    a2 = torch.selu(h2)
    out = a2 @ W3 if b3 is None else torch.baddbmm(b3, a2, W3)
    T1 = _dselu(h1).unsqueeze(-2) * W1.unsqueeze(1)  # (n_nets, m, dc, h)
    T2 = _dselu(h2).unsqueeze(-2) * (T1 @ W2.unsqueeze(1))
    return out, (T2 @ W3.unsqueeze(1)).mT


# --------------------------------------------------------------------------- fast path
_ROWS_MAX = 6  # no-grad batches up to this size run row by row, larger ones by lanes


class _FlowKernel(torch.autograd.Function):
    """φ and J of a flow by the lane kernels as one autograd node: the forward records a tape of
    every chunk, the backward kernel :func:`cnfctl.core.flow_kernels.flow_lanes_backward` runs the
    couplings in reverse on it. Inputs ``(flow, x (n, d), *params)`` in layout order."""

    @staticmethod
    def forward(ctx: Any, flow: Flow, x: Tensor, *params: Tensor) -> tuple[Tensor, Tensor]:
        from cnfctl.core import flow_kernels as fk

        hw, h, w, nc, odd, bound = flow._kernel_args(list(params))
        ctx.tapes = _tapes(x.shape[0], flow, w)
        phi, jac = fk.flow_lanes_forward(hw, h, w, _numpy(x), nc, odd, bound, ctx.tapes)
        ctx.flow = flow
        ctx.save_for_backward(x, *params)
        return torch.from_numpy(phi), torch.from_numpy(jac)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, g_phi: Tensor, g_jac: Tensor) -> tuple[Tensor | None, ...]:
        from cnfctl.core import flow_kernels as fk

        flow = ctx.flow
        x, *params = ctx.saved_tensors
        hw, h, w, nc, odd, bound = flow._kernel_args(params)
        g_x, g_w = fk.flow_lanes_backward(
            hw, h, w, _numpy(g_phi), _numpy(g_jac), nc, odd, bound, ctx.tapes
        )
        grads = torch.from_numpy(g_w).split(flow._sizes_flat)
        g_params = [g.view(p.shape) for g, p in zip(grads, params, strict=True)]
        return None, (torch.from_numpy(g_x) if ctx.needs_input_grad[1] else None), *g_params


_TAPES: list[Any] = []  # tape buffers of the lane kernels, reused when no autograd graph holds one
_TAPES_MAX = 4
_TAPES_LOCK = threading.Lock()


def _tapes(n_rows: int, flow: Flow, w: np.ndarray) -> Any:
    """Tape buffers of :func:`cnfctl.core.flow_kernels.tapes` for ``n_rows`` rows (``0``: one
    chunk, for a forward pass without backward). A buffer that no autograd graph holds any more
    (only this pool refers to it) is reused, as a fresh one costs a page fault per 4 KB on first
    touch."""
    from cnfctl.core import flow_kernels as fk

    n_chunks = max(1, -(-n_rows // fk.LANES))
    d, h, nc, ns = flow.d, flow.hidden, len(flow._sizes), 2 if flow.odd else 1
    with _TAPES_LOCK:
        for t in _TAPES:
            # references: the pool, ``t`` and getrefcount's argument; none from a graph
            if sys.getrefcount(t) == 3 and _fits(t, n_chunks, d, h, nc, ns, w.dtype):
                return t
        t = fk.tapes(n_chunks, d, h, nc, ns, w)
        if len(_TAPES) >= _TAPES_MAX:
            _TAPES.pop(0)
        _TAPES.append(t)
        return t


def _fits(t: Any, n_chunks: int, d: int, h: int, nc: int, ns: int, dtype: np.dtype) -> bool:
    """Tape buffers ``t`` have room for ``n_chunks`` chunks of this flow's arrays."""
    return (
        t.Z.dtype == dtype
        and t.Z.shape[0] >= n_chunks
        and t.Z.shape[2] == d
        and t.A1.shape[1:5] == (nc, 2, ns, h)
    )


def _numpy(t: Tensor) -> np.ndarray:
    """A C-contiguous numpy view (or copy) of ``t``."""
    return t.detach().contiguous().numpy()


class Flow(torch.nn.Module):
    """φ: R^d → R^d, RealNVP affine couplings, with an exact batched Jacobian (docs/method.md,
    The flow).

    Args:
        d: dimension (>= 1).
        layers: number of layers, each a pair of couplings; ``0`` is the identity (no parameters).
        hidden: width of the two hidden layers of every ``s`` and ``t`` MLP.
        odd: antipodal-equivariant flow (``s`` even, ``t`` odd): ``φ(−x) = −φ(x)``.
        init: ``"identity"`` (last layers zero, φ = id) or ``"xavier"`` (random diffeomorphism).
        scale_bound: bound of the log-scale, ``s = scale_bound · tanh(raw / scale_bound)``.

    Attributes ``d``, ``odd``, ``layers``, ``hidden``, ``scale_bound`` mirror the arguments.
    """

    def __init__(
        self,
        d: int,
        layers: int = 2,
        hidden: int = 16,
        odd: bool = False,
        init: str = "identity",
        scale_bound: float = 2.0,
    ) -> None:
        super().__init__()
        if isinstance(d, bool) or not isinstance(d, int) or d < 1:
            raise ConfigError(f"flow dimension d={d!r} is invalid; it must be an integer >= 1")
        if isinstance(layers, bool) or not isinstance(layers, int) or layers < 0:
            raise ConfigError(f"flow layers={layers!r} is invalid; it must be an integer >= 0")
        if isinstance(hidden, bool) or not isinstance(hidden, int) or hidden < 1:
            raise ConfigError(f"flow hidden={hidden!r} is invalid; it must be an integer >= 1")
        if init not in _INITS:
            raise ConfigError(f"flow init={init!r} is unknown; allowed: {', '.join(_INITS)}")
        if not (isinstance(scale_bound, int | float) and 0 < scale_bound <= _MAX_SCALE_BOUND):
            raise ConfigError(
                f"flow scale_bound={scale_bound!r} is invalid; it must be in "
                f"(0, {_MAX_SCALE_BOUND}] so that exp(s) stays finite in float32"
            )
        self.d = d
        self.layers = layers
        self.hidden = hidden
        self.odd = bool(odd)
        self.init = init
        self.scale_bound = float(scale_bound)
        self._da = d // 2  # size of the first block z_a (0 when d == 1)
        self._split = [self._da, d - self._da]
        # Per coupling: (conditioner size, transformed size); couplings alternate the roles.
        if d == 1:
            self._sizes = [(1, 1)] * (2 * layers)
            self._n_nets = 1 if self.odd else 2
        else:
            da, db = self._da, d - self._da
            self._sizes = [(da, db), (db, da)] * layers
            self._n_nets = 2
        no_b3 = self.odd and d > 1  # odd: s̃ = s(z) + s(−z), t̃ = t(z) − t(−z), no output bias
        self._names: list[tuple[str, ...]] = []
        for k, (dc, do) in enumerate(self._sizes):
            names = tuple(f"c{k}_{p}" for p in _PARAM_NAMES[: 5 if no_b3 else 6])
            self._names.append(names)
            n = self._n_nets
            shapes = [
                (n, dc, hidden),
                (n, 1, hidden),
                (n, hidden, hidden),
                (n, 1, hidden),
                (n, hidden, do),
                (n, 1, do),
            ]
            for name, shape in zip(names, shapes, strict=False):
                self.register_parameter(name, torch.nn.Parameter(torch.zeros(shape)))
        self.register_buffer("_eye", torch.eye(d), persistent=False)
        self._flat_names = [n for names in self._names for n in names]
        self._sizes_flat = [self._parameters[n].numel() for n in self._flat_names]
        self._flat: Tensor | None = None
        self._ptrs: list[int] = []
        self.reset_parameters()

    # ------------------------------------------------------------------ parameters
    def reset_parameters(self) -> None:
        """Re-initialize according to ``self.init`` (Xavier-uniform weights, zero biases)."""
        p = self._parameters
        with torch.no_grad():
            for names in self._names:
                for name in names:
                    param = p[name]
                    param.zero_()
                    xavier = name.endswith(("W1", "W2")) or (
                        name.endswith("W3") and self.init == "xavier"
                    )
                    if xavier:
                        for net in param:  # one (fan_in, fan_out) matrix per network
                            torch.nn.init.xavier_uniform_(net)

    def num_parameters(self) -> int:
        """Number of trainable scalars."""
        return sum(p.numel() for p in self.parameters())

    def extra_repr(self) -> str:
        return (
            f"d={self.d}, layers={self.layers}, hidden={self.hidden}, odd={self.odd}, "
            f"init={self.init!r}, scale_bound={self.scale_bound}"
        )

    def _coupling_params(self, k: int) -> list[Tensor | None]:
        """``[W1, b1, W2, b2, W3, b3]`` of coupling ``k`` (``b3`` None for the odd flow)."""
        p = self._parameters
        params: list[Tensor | None] = [p[name] for name in self._names[k]]
        return params + [None] * (6 - len(params))

    # ------------------------------------------------------------------ public API
    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(phi, jac)`` at ``x`` of shape (..., d): phi (..., d), jac[..., i, j] = ∂φ_i/∂x_j.

        One batched pass, exact, differentiable w.r.t. the parameters and ``x``."""
        d = self.d
        if x.shape[-1] != d:
            raise ConfigError(f"flow input has last dimension {x.shape[-1]}; expected d={d}")
        if self.layers == 0:
            return x, self._eye.to(x.dtype).expand(*x.shape, d)
        if d == 1:
            return self._forward_1d(x)
        flat = x if x.dim() == 2 else x.reshape(-1, d)
        params = self._layout_params()
        if self._kernel_ok(flat, params):
            phi, jac = self._kernel_couplings(flat, params)
        else:
            phi, jac = self._couplings(flat)
        if x.dim() == 2:
            return phi, jac
        return phi.reshape(x.shape), jac.reshape(*x.shape, d)

    def _couplings(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """The reference: all couplings on x (n, d) with their Jacobian, eager torch (any order of
        autograd). Returns φ (n, d) and J (n, d, d)."""
        n = x.shape[0]
        z1, z2 = x.split_with_sizes(self._split, 1)  # blocks (n, da), (n, db)
        eye = self._eye.to(x.dtype).expand(n, -1, -1)
        J1, J2 = eye.split_with_sizes(self._split, 1)  # ∂z_a/∂x, ∂z_b/∂x (n, ., d)
        for k in range(len(self._sizes)):
            z2, J2 = self._coupling(k, z1, z2, J1, J2)
            z1, z2, J1, J2 = z2, z1, J2, J1  # swap roles for the next one
        return torch.cat([z1, z2], 1), torch.cat([J1, J2], 1)

    def _coupling(
        self, k: int, z1: Tensor, z2: Tensor, J1: Tensor, J2: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Coupling ``k``: ``z_b' = z_b ⊙ exp(s(z_a)) + t(z_a)`` and ``J_b' = diag(exp(s)) J_b +
        C J_a``, ``C = diag(z_b ⊙ exp(s) ⊙ (1 − tanh²)) ∂raw/∂z_a + ∂t/∂z_a``."""
        n = z1.shape[0]
        params = self._coupling_params(k)
        if self.odd:  # s̃ = s(z) + s(−z), t̃ = t(z) − t(−z); d/dz of the (−z) half flips sign
            out, M = _mlp_and_jacobian(torch.cat([z1, -z1]).expand(2, -1, -1), *params)
            raw, t = out[0, :n] + out[0, n:], out[1, :n] - out[1, n:]
            Ms, Mt = M[0, :n] - M[0, n:], M[1, :n] + M[1, n:]
        else:
            out, M = _mlp_and_jacobian(z1.expand(2, -1, -1), *params)
            raw, t, Ms, Mt = out[0], out[1], M[0], M[1]
        b = self.scale_bound
        th = torch.tanh(raw / b)
        es = torch.exp(b * th)  # exp(s), s = b tanh(raw / b)
        e2 = z2 * es
        C = Mt + (e2 * (1 - th * th)).unsqueeze(-1) * Ms  # ∂z_b'/∂z_a (n, do, dc)
        return e2 + t, es.unsqueeze(-1) * J2 + C @ J1

    def _conditioner(self, k: int, c: Tensor) -> tuple[Tensor, Tensor | None]:
        """(s, t) of coupling ``k`` at conditioner input ``c`` (N, dc); values only (``t`` is None
        for the odd flow of d = 1)."""
        params = self._coupling_params(k)
        n = c.shape[0]
        if self.odd and self.d > 1:
            out = _mlp(torch.cat([c, -c]).expand(2, -1, -1), *params)
            raw, t = out[0, :n] + out[0, n:], out[1, :n] - out[1, n:]
        else:
            out = _mlp(c.expand(self._n_nets, -1, -1), *params)
            raw, t = out[0], (out[1] if self._n_nets == 2 else None)
        return self.scale_bound * torch.tanh(raw / self.scale_bound), t

    def phi(self, x: Tensor) -> Tensor:
        """φ(x) only (no Jacobian), x of shape (..., d); the reference arithmetic."""
        d = self.d
        if x.shape[-1] != d:
            raise ConfigError(f"flow input has last dimension {x.shape[-1]}; expected d={d}")
        if self.layers == 0:
            return x
        if d == 1:
            a, b = self._affine_1d(x)
            return x * a + b
        z1, z2 = x.reshape(-1, d).split_with_sizes(self._split, 1)
        for k in range(len(self._sizes)):
            s, t = self._conditioner(k, z1)
            z1, z2 = z2 * torch.exp(s) + t, z1
        return torch.cat([z1, z2], -1).reshape(x.shape)

    def inverse(self, y: Tensor) -> Tensor:
        """φ⁻¹(y), exact (each coupling is inverted in closed form), y of shape (..., d)."""
        d = self.d
        if y.shape[-1] != d:
            raise ConfigError(f"flow input has last dimension {y.shape[-1]}; expected d={d}")
        if self.layers == 0:
            return y
        if d == 1:
            a, b = self._affine_1d(y)
            return (y - b) / a
        z1, z2 = y.reshape(-1, d).split_with_sizes(self._split, 1)
        for k in reversed(range(len(self._sizes))):
            # After coupling k: z1 = transformed block, z2 = its conditioner.
            s, t = self._conditioner(k, z2)
            z1, z2 = z2, (z1 - t) * torch.exp(-s)
        return torch.cat([z1, z2], -1).reshape(y.shape)

    # ------------------------------------------------------------------ fast path
    def _layout_params(self) -> list[Tensor]:
        """The coupling parameters in the flat layout's order."""
        p = self._parameters
        return [p[n] for n in self._flat_names]

    def _kernel_ok(self, x: Tensor, params: list[Tensor]) -> bool:
        """The numba path applies: selected, CPU, float32/float64, parameters of x's dtype."""
        w = params[0]
        return (
            _MODE[0] == "numba"
            and x.device.type == "cpu"
            and w.device.type == "cpu"
            and x.dtype == w.dtype
            and x.dtype in (torch.float32, torch.float64)
        )

    def _pack(self, params: list[Tensor]) -> None:
        """Keep the parameters views of one flat buffer (layout order) that the kernels read; after
        ``.to()``, ``load_state_dict(assign=True)`` or ``vector_to_parameters`` moved their storage,
        the current values are copied into a new buffer and the parameters re-pointed to it."""
        ptrs = list(map(Tensor.data_ptr, params))
        if self._flat is None or ptrs != self._ptrs:
            with torch.no_grad():
                flat = torch.cat([p.detach().reshape(-1) for p in params])
            for p, v in zip(params, flat.split(self._sizes_flat), strict=True):
                p.data = v.view(p.shape)
            self._flat = flat
            self._flat_np = flat.numpy()
            self._ptrs = list(map(Tensor.data_ptr, params))

    def _kernel_args(
        self, params: list[Tensor]
    ) -> tuple[tuple[int, ...], int, np.ndarray, int, bool, float]:
        """``(hw, h, w, n_couplings, odd, bound)`` for :mod:`cnfctl.core.flow_kernels`."""
        self._pack(params)
        return (
            (0,) * self.hidden,
            self.hidden,
            self._flat_np,
            len(self._sizes),
            self.odd,
            self.scale_bound,
        )

    def _kernel_couplings(self, x: Tensor, params: list[Tensor]) -> tuple[Tensor, Tensor]:
        """φ (n, d) and J (n, d, d) by the numba kernels (autograd through :class:`_FlowKernel`)."""
        from cnfctl.core import flow_kernels as fk

        if torch.is_grad_enabled() and (x.requires_grad or params[0].requires_grad):
            return _FlowKernel.apply(self, x, *params)
        hw, h, w, nc, odd, bound = self._kernel_args(params)
        xn = _numpy(x)
        if x.shape[0] <= _ROWS_MAX:
            phi, jac = fk.flow_rows(hw, h, w[None], max(x.shape[0], 1), xn, nc, odd, bound)
        else:
            phi, jac = fk.flow_lanes_forward(hw, h, w, xn, nc, odd, bound, _tapes(0, self, w))
        return torch.from_numpy(phi), torch.from_numpy(jac)

    # ------------------------------------------------------------------ d = 1
    def _affine_1d(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """For d = 1, φ(x) = a·x + b: the couplings are affine maps with constant conditioners."""
        c = torch.ones(1, 1, dtype=x.dtype, device=x.device)
        a = torch.ones(1, dtype=x.dtype, device=x.device)
        b = torch.zeros(1, dtype=x.dtype, device=x.device)
        for k in range(len(self._sizes)):
            s, t = self._conditioner(k, c)
            es = torch.exp(s.reshape(1))
            a = a * es
            b = b * es + (t.reshape(1) if t is not None else 0.0)
        return a, b

    def _forward_1d(self, x: Tensor) -> tuple[Tensor, Tensor]:
        a, b = self._affine_1d(x)
        return x * a + b, a.expand(*x.shape, 1)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_flat"], state["_ptrs"] = None, []  # re-packed on first use
        state.pop("_flat_np", None)
        return state

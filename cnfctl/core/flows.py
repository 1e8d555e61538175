"""The flow φ: a RealNVP diffeomorphism of R^d with its exact Jacobian (SPEC §2).

``Flow(d, layers, ...)`` is ``φ = φ_K ∘ … ∘ φ_1``; each of the ``layers`` layers is a pair of affine
couplings (the second swaps the roles of the two blocks), so every coordinate is transformed:

    z_b' = z_b ⊙ exp(s(z_a)) + t(z_a),    z_a' = z_a                                 (SPEC §2)

with ``z_a`` the first ``floor(d/2)`` coordinates and ``z_b`` the rest (then swapped). ``s`` and
``t`` are MLPs with two hidden layers of width ``hidden`` and SELU activations. The log-scale is
bounded smoothly, ``s = scale_bound · tanh(raw / scale_bound)``: ``|s| <= scale_bound`` and
``exp(s) <= exp(scale_bound)`` whatever the weights, so large weights saturate the ``tanh`` instead
of producing ``inf`` (``t`` is a finite MLP output for finite weights).

Jacobian. ``flow(x)`` returns ``(phi, jac)`` in one batched pass, ``jac[..., i, j] = ∂φ_i/∂x_j``
exact. It is propagated analytically: inside each conditioner by the chain rule (``Linear -> W``,
``SELU -> σ'(h)``, computed from the SELU output in one pass), using forward-mode tangents when the
conditioner input is 1-D and reverse-mode cotangents when the output is 1-D (one tangent either
way for d = 2, 3), then through the coupling block

    ∂(z_a', z_b')/∂(z_a, z_b) = [[I, 0], [diag(z_b ⊙ exp(s) ⊙ (1 − tanh²)) ∂raw/∂z_a + ∂t/∂z_a,
                                           diag(exp(s))]],

multiplied into the running Jacobian with batched products. No backward passes, no ``torch.func``.
``phi`` and ``jac`` back-propagate to the parameters and to ``x`` (PPO does).

Execution paths (same arithmetic, same values to float round-off; the flow runs once per control
step and once per PPO minibatch, where the cost is the number of kernel calls, not flops):

- with autograd enabled (training), for d = 2, 3 (couplings with a 1-D conditioner or a 1-D
  output): all couplings form **one** autograd node (``_FlowFunction``) whose backward is written
  out by the chain rule — SELU' and SELU'' are taken from the SELU outputs, no double backward of
  SELU, no slicing nodes. Not twice differentiable (``once_differentiable``); its gradient is
  checked against autograd in float64 (``gradcheck``, tests/test_flows.py);
- without autograd and at most 64 CPU rows (the control loop, batch 1 to ``n_envs``): numpy on
  views of the parameters (a numpy call on a tiny array costs a fraction of a torch call);
- otherwise (d >= 4, no-grad larger batches): the eager torch ops below in ``_couplings``.

Odd (antipodal-equivariant) variant, ``odd=True`` (SPEC §2, needed by CNF-TI): every coupling uses
``s̃(z) = s(z) + s(−z)`` (even) and ``t̃(z) = t(z) − t(−z)`` (odd), hence ``φ(−x) = −φ(x)``,
``φ(0) = 0`` and ``J(−x) = J(x)``, with the same parameters. The last-layer bias of ``t`` would
cancel in ``t̃``, so for ``d >= 2`` the output layers of the odd flow's networks have no bias
(a constant offset of ``s̃`` is still representable through the hidden biases): every parameter
influences φ.

``d = 1``: there is no second block to condition on, so each coupling's conditioner is evaluated
on the constant input ``1``: ``s`` and ``t`` are learned constants and ``φ(x) = a·x + b``
(``a > 0``) is an affine diffeomorphism, a composition of affine couplings. With ``odd=True``
the ``t`` networks are not created and ``φ(x) = a·x``: odd, ``φ(0) = 0``, exactly invertible.
(In one dimension a consensus flow can only rescale the gain anyway; affine keeps φ⁻¹ exact.)

Initialization: ``init="identity"`` zeroes the last linear layer of every ``s`` and ``t`` (φ = id
at init, still trainable: the first gradient step moves those layers, then all others);
``init="xavier"`` uses Xavier-uniform weights everywhere (a random diffeomorphism, the SPEC
reference). Biases start at zero in both.

Storage: the ``s`` and ``t`` MLPs of one coupling are stored stacked along a leading "network"
dimension (index 0 = ``s``, 1 = ``t``), parameters ``c{k}_W1 … c{k}_b3`` for coupling ``k`` with
weights laid out (in, out), and evaluated together with batched matrix products: the same pair of
MLPs, fewer kernel calls (the flow runs once per control step).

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

import math
import operator

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from cnfctl.errors import ConfigError

__all__ = ["Flow"]

_SELU_ALPHA = 1.6732632423543772848170429916717
_SELU_SCALE = 1.0507009873554804934193349852946
_INITS = ("identity", "xavier")
_MAX_SCALE_BOUND = 80.0  # exp(80) ~ 5.5e34 < float32 max ~ 3.4e38

# Hot-path aliases (fewer attribute look-ups per call; the flow runs once per control step).
_selu = torch.selu
_A, _S = _SELU_ALPHA, _SELU_SCALE
_elu_bw = getattr(torch.ops.aten.elu_backward.default, "_op", torch.ops.aten.elu_backward.default)
_tanh_bw = getattr(torch.ops.aten.tanh_backward.default, "_op",
                   torch.ops.aten.tanh_backward.default)
_ht_bw = getattr(torch.ops.aten.hardtanh_backward.default, "_op",
                 torch.ops.aten.hardtanh_backward.default)
_baddbmm = torch.baddbmm
_bmm = torch.bmm
_addcmul = torch.addcmul
_tanh = torch.tanh
_exp = torch.exp
_cat = torch.cat
_stack = torch.stack


def _dselu(a: Tensor) -> Tensor:
    """SELU'(h) from the output ``a = SELU(h)`` (``elu_backward`` of a broadcast one; a weight
    broadcast along the batch as ``elu_backward``'s grad takes a ~10x slower kernel path, so the
    weights are multiplied in afterwards)."""
    return _elu_bw(a.new_ones(()).expand_as(a), _A, _S, 1.0, True, a)


def _local_jacobian(W1: Tensor, W2: Tensor, W3: Tensor, a1: Tensor, a2: Tensor,
                    dc: int, do: int) -> Tensor:
    """∂out/∂c of the stacked (s, t) MLPs by forward mode with ``dc`` tangents (general d):
    returns (2, dc, m, do), entry [k, j, n, o] = ∂out[k, n, o]/∂c[n, j]."""
    m = a1.shape[1]
    T = W1.unsqueeze(2) * _dselu(a1).unsqueeze(1)                        # (2, dc, m, h)
    T = _bmm(T.reshape(2, dc * m, -1), W2).view(2, dc, m, -1)
    T = _elu_bw(T, _A, _S, 1.0, True, a2.unsqueeze(1))
    return _bmm(T.reshape(2, dc * m, -1), W3).view(2, dc, m, do)


def _neg(g: Tensor, a: Tensor) -> Tensor:
    """``g`` where the SELU output ``a < 0`` (there σ'' = σ' = a + αλ; σ'' = 0 where a > 0), else
    0: one masking kernel, no bool tensor. At ``a == 0`` σ'' counts as 0, as in autograd's
    ``elu_double_backward``, so gradients match the eager path even at the kink."""
    return _ht_bw(g, a, -math.inf, 0.0)


def _cond_fwd(mode: int, odd: bool, z1: Tensor, W1: Tensor, b1: Tensor, W2: Tensor, b2: Tensor,
              W3: Tensor, b3: Tensor | None) -> tuple[Tensor, Tensor, Tensor, Tensor, tuple]:
    """Value and local Jacobian of the stacked (s, t) MLPs of one coupling (no autograd).

    ``mode`` 0 (``dc == 1``, one forward tangent) or 1 (``do == 1``, one reverse cotangent);
    ``z1`` (n, dc), ``W1`` (2, dc, h), ``b1`` (2, 1, h), ``W2`` (2, h, h), ``b2`` (2, 1, h),
    ``W3`` (2, h, do), ``b3`` (2, 1, do) or None. Returns the raw log-scale ``raw`` and shift
    ``t`` (n, do), their Jacobians w.r.t. ``z1`` ``Ms``, ``Mt`` ((n, do) in mode 0, (n, dc) in
    mode 1) — with ``odd`` the networks run on ``±z1``, combined into s(z) + s(−z),
    t(z) − t(−z) — and what :func:`_cond_bwd` needs. SELU' is taken from the SELU outputs."""
    n = z1.shape[0]
    c = _cat([z1, -z1]) if odd else z1
    if mode == 0:
        a1 = _selu(_addcmul(b1, c, W1))
    else:
        a1 = _selu(_baddbmm(b1, c.expand(2, -1, c.shape[1]), W1))
    a2 = _selu(_baddbmm(b2, a1, W2))
    out = _bmm(a2, W3) if b3 is None else _baddbmm(b3, a2, W3)
    if mode == 0:    # forward tangent: T1 = σ'1 W1, U2 = T1 W2, T2 = σ'2 U2, M = T2 W3
        X1 = _dselu(a1) * W1
        X2 = _bmm(X1, W2)
        X3 = _elu_bw(X2, _A, _S, 1.0, True, a2)
        M = _bmm(X3, W3)
    else:            # cotangent: R2 = σ'2 W3^T, V1 = R2 W2^T, R1 = σ'1 V1, M = R1 W1^T
        X1 = _dselu(a2) * W3.mT
        X2 = _bmm(X1, W2.mT)
        X3 = _elu_bw(X2, _A, _S, 1.0, True, a1)
        M = _bmm(X3, W1.mT)
    saved = (c, W1, W2, W3, a1, a2, X1, X2, X3)
    if odd:  # s~ = s(c) + s(-c), t~ = t(c) - t(-c); d/dz1 flips the signs of the -c half
        (o0, o1), (m0, m1) = out, M
        return o0[:n] + o0[n:], o1[:n] - o1[n:], m0[:n] - m0[n:], m1[:n] + m1[n:], saved
    return (*out.unbind(0), *M.unbind(0), saved)


def _cond_bwd(mode: int, odd: bool, saved: tuple, has_b3: bool, need_z: bool, g_raw: Tensor,
              g_t: Tensor, g_Ms: Tensor, g_Mt: Tensor) -> tuple:
    """Vector-Jacobian product of :func:`_cond_fwd`: gradients of (z1, W1, b1, W2, b2, W3, b3)
    from those of (raw, t, Ms, Mt). SELU'' enters through :func:`_neg`."""
    c, W1, W2, W3, a1, a2, X1, X2, X3 = saved
    g_out, g_M = _stack([g_raw, g_t]), _stack([g_Ms, g_Mt])
    if odd:  # back to the ±c rows: signs (+, +), (+, -) for out; (+, -), (+, +) for M
        P, Q = _odd_signs(g_out)
        m = c.shape[0]
        g_out = (g_out.unsqueeze(1) * P).reshape(2, m, -1)
        g_M = (g_M.unsqueeze(1) * Q).reshape(2, m, -1)
    W3t = W3.mT
    if mode == 0:
        T1, U2, T2 = X1, X2, X3
        gT2 = _bmm(g_M, W3t)
        gW3 = _baddbmm(_bmm(a2.mT, g_out), T2.mT, g_M)
        gU2 = _elu_bw(gT2, _A, _S, 1.0, True, a2)
        # h2 -> a2 (σ'), and T2 = σ'(h2) U2 (σ''): gh2 = σ' g_a2 + σ'' U2 g_T2
        gh2 = _elu_bw(_addcmul(_bmm(g_out, W3t), gT2, _neg(U2, a2)), _A, _S, 1.0, True, a2)
        W2t = W2.mT
        gW2 = _baddbmm(_bmm(a1.mT, gh2), T1.mT, gU2)
        gT1 = _bmm(gU2, W2t)
        W1e = W1.expand_as(a1)
        gh1 = _elu_bw(_addcmul(_bmm(gh2, W2t), gT1, _neg(W1e, a1)), _A, _S, 1.0, True, a1)
        gW1 = _addcmul(_elu_bw(gT1, _A, _S, 1.0, True, a1), c, gh1).sum(1, keepdim=True)
    else:
        R2, V1, R1 = X1, X2, X3
        gR1 = _bmm(g_M, W1)
        gV1 = _elu_bw(gR1, _A, _S, 1.0, True, a1)
        gR2 = _bmm(gV1, W2)
        gW3 = _baddbmm(_elu_bw(gR2, _A, _S, 1.0, True, a2).sum(1, keepdim=True).mT,
                       a2.mT, g_out)
        # a2 -> out (g_out W3^T) and R2 = σ'(h2) W3^T (σ''): gh2 = W3^T (σ' g_out + σ'' g_R2)
        gh2 = _elu_bw(_neg(gR2, a2) + g_out, _A, _S, 1.0, True, a2) * W3t
        gW2 = _baddbmm(_bmm(gV1.mT, R2), a1.mT, gh2)
        gh1 = _elu_bw(_addcmul(_bmm(gh2, W2.mT), gR1, _neg(V1, a1)), _A, _S, 1.0, True, a1)
        gW1 = _baddbmm(_bmm(g_M.mT, R1), c.expand(2, -1, c.shape[1]).mT, gh1)
    gz = None
    if need_z:
        gz = _bmm(gh1, W1.mT).sum(0)
        if odd:
            n = gz.shape[0] // 2
            gz = gz[:n] - gz[n:]
    gb3 = g_out.sum(1, keepdim=True) if has_b3 else None
    return gz, gW1, gh1.sum(1, keepdim=True), gW2, gh2.sum(1, keepdim=True), gW3, gb3


class _FlowFunction(torch.autograd.Function):
    """All couplings of a flow (modes 0/1 only) as one autograd node: forward = the eager
    :meth:`Flow._couplings` arithmetic without graph recording, backward hand-written (chain
    rule through the couplings in reverse, :func:`_cond_bwd` inside). Inputs ``(flow, z, *params)``
    with ``params`` in coupling order; outputs φ (n, d) and JT (d, n, d). Not twice
    differentiable; checked against autograd by gradcheck (tests/test_flows.py)."""

    @staticmethod
    def forward(ctx, flow, z, *params):  # noqa: ANN001, ANN205
        odd, inv_b, b, d = flow.odd, flow._inv_bound_t, flow._bound_t, flow.d
        n = z.shape[0]
        z1, z2 = z.split_with_sizes(flow._split, 1)
        JT1, JT2 = flow._seed_a, flow._seed_b
        tape = []
        i = 0
        for _, _, _, mode in flow._plan:
            k = 5 if odd else 6
            W1, b1, W2, b2, W3, *b3 = params[i:i + k]
            i += k
            raw, t, Ms, Mt, saved = _cond_fwd(mode, odd, z1, W1, b1, W2, b2, W3,
                                              b3[0] if b3 else None)
            th = _tanh(raw * inv_b)
            es = _exp(th * b)                      # exp(s), s = bound tanh(raw / bound)
            e2 = z2 * es
            q = _tanh_bw(e2, th)                   # ∂z_b'/∂raw = z_b exp(s) (1 - tanh²)
            C = _addcmul(Mt, q, Ms)                # ∂z_b'/∂c
            if mode == 0:    # C (n, do)
                JT2n = _addcmul(es * JT2, C, JT1)
            else:            # C (n, dc)
                JT2n = _addcmul((JT1 * C).sum(-1, keepdim=True), es, JT2)
            tape.append((mode, saved, th, es, e2, q, C, Ms, z2, JT1, JT2, bool(b3)))
            z1, z2, JT1, JT2 = e2 + t, z1, JT2n, JT1
        ctx.tape, ctx.odd, ctx.b, ctx.inv_b = tape, odd, b, inv_b
        ctx.split = flow._split
        return _cat([z1, z2], -1), _cat([JT1.expand(d, n, -1), JT2.expand(d, n, -1)], -1)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_phi, g_JT):  # noqa: ANN001, ANN205
        odd, b, inv_b = ctx.odd, ctx.b, ctx.inv_b
        G1, G2 = g_phi.split_with_sizes(ctx.split, 1)      # state grads (z1, z2, JT1, JT2)
        GJ1, GJ2 = g_JT.split_with_sizes(ctx.split, 2)
        grads: list[Tensor | None] = []
        last = len(ctx.tape) - 1
        for k in range(last, -1, -1):
            mode, saved, th, es, e2, q, C, Ms, z2, JT1, JT2, has_b3 = ctx.tape[k]
            # Output state of coupling k: (z2', z1, JT2', JT1); incoming grads (G1, G2, GJ1, GJ2).
            g_z2n, g_JT2n = G1, GJ1
            if mode == 0:    # JT2' = es JT2 + C JT1
                g_C = (g_JT2n * JT1).sum(0)
                g_es = (g_JT2n * JT2).sum(0)
                g_JT1 = (g_JT2n * C).sum(-1, keepdim=True) if k > 0 else None
                g_q = g_C * Ms
            else:            # JT2' = sum(JT1 C) + es JT2
                g_C = (g_JT2n * JT1).sum(0)
                g_es = (g_JT2n * JT2).sum(0)
                g_JT1 = g_JT2n * C if k > 0 else None
                g_q = (g_C * Ms).sum(-1, keepdim=True)
            g_JT2 = g_JT2n * es if k > 1 else None     # coupling 0/1: JT2 is a constant seed
            g_Ms = g_C * q
            u = 1.0 - th * th
            g_e2 = _addcmul(g_z2n, g_q, u)             # q = e2 u; z2' = e2 + t
            g_es = _addcmul(g_es, g_e2, z2)             # e2 = z2 es
            g_th = _addcmul(g_es * es * b, g_q * e2, th, value=-2.0)   # es = exp(b th), u(th)
            g_raw = g_th * u * inv_b                    # th = tanh(raw / b)
            gz, *gw = _cond_bwd(mode, odd, saved, has_b3, True, g_raw, g_z2n, g_Ms, g_C)
            grads[:0] = gw if has_b3 else gw[:5]
            # Input state (z1, z2, JT1, JT2): z1 feeds the conditioner and passes on as z2.
            G1, G2 = G2 + gz, g_e2 * es
            GJ1 = GJ2 if g_JT1 is None else (g_JT1 if GJ2 is None else GJ2 + g_JT1)
            GJ2 = g_JT2
        g_z = _cat([G1, G2], -1) if ctx.needs_input_grad[1] else None
        return (None, g_z, *grads)


_ODD_SIGNS: dict[tuple, tuple[Tensor, Tensor]] = {}


def _odd_signs(like: Tensor) -> tuple[Tensor, Tensor]:
    """Sign patterns (2 networks, 2 halves, 1, 1) of the odd combination, for the values
    (s: +, +; t: +, -) and for the Jacobians (s: +, -; t: +, +), in ``like``'s dtype/device."""
    key = (like.dtype, like.device)
    hit = _ODD_SIGNS.get(key)
    if hit is None:
        mk = lambda v: torch.tensor(v, dtype=like.dtype, device=like.device).view(2, 2, 1, 1)  # noqa: E731
        hit = _ODD_SIGNS[key] = (mk([1.0, 1.0, 1.0, -1.0]), mk([1.0, -1.0, 1.0, 1.0]))
    return hit


_flow_apply = _FlowFunction.apply

# Small no-grad batches (the control loop: batch 1 to n_envs) run on numpy views of the
# parameters: the same arithmetic, but a numpy call on a tiny array costs a fraction of a torch
# kernel call. Larger batches, autograd and non-CPU tensors use the torch path.
_NP_MAX_ROWS = 64
_SA = _SELU_ALPHA * _SELU_SCALE
_np_min, _np_expm1, _np_copyto = np.minimum, np.expm1, np.copyto
_np_tanh, _np_exp, _np_cat = np.tanh, np.exp, np.concatenate


def _np_selu(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SELU(h) and SELU'(h) (``expm1`` for h <= 0, as torch's kernel)."""
    m = _np_min(h, 0.0)
    e = _np_expm1(m)
    e *= _SA
    a = h - m         # max(h, 0), exactly
    a *= _S
    a += e
    e += _SA          # SELU' where h <= 0 ...
    _np_copyto(e, _S, where=h > 0.0)   # ... and λ where h > 0
    return a, e



# Coupling parameter names, in the order the forward pass unpacks them.
_PARAM_NAMES = ("W1", "b1", "W2", "b2", "W3", "b3")


class Flow(torch.nn.Module):
    """φ: R^d → R^d, RealNVP affine couplings, with an exact batched Jacobian (SPEC §2).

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
            raise ConfigError(f"flow scale_bound={scale_bound!r} is invalid; it must be in "
                              f"(0, {_MAX_SCALE_BOUND}] so that exp(s) stays finite in float32")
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
            sizes = [(1, 1)] * (2 * layers)
            n_nets = 1 if self.odd else 2
        else:
            da, db = self._da, d - self._da
            sizes = [(da, db), (db, da)] * layers
            n_nets = 2
        self._sizes = sizes
        self._n_nets = n_nets
        self._names: list[tuple[str, ...]] = []
        # Forward-pass plan per coupling: parameter getter, sizes, Jacobian mode
        # (0: one forward tangent, dc == 1; 1: one cotangent, do == 1; 2: dc tangents).
        self._plan: list[tuple[operator.itemgetter, int, int, int]] = []
        for k, (dc, do) in enumerate(sizes):
            no_b3 = self.odd and d > 1  # odd: s̃ = s(z) + s(−z), t̃ = t(z) − t(−z), no out bias
            names = tuple(f"c{k}_{p}" for p in _PARAM_NAMES[: 5 if no_b3 else 6])
            self._names.append(names)
            mode = 0 if dc == 1 else (1 if do == 1 else 2)
            self._plan.append((operator.itemgetter(*names), dc, do, mode))
            shapes = [(n_nets, dc, hidden), (n_nets, 1, hidden), (n_nets, hidden, hidden),
                      (n_nets, 1, hidden), (n_nets, hidden, do), (n_nets, 1, do)]
            for name, shape in zip(names, shapes[: len(names)], strict=True):
                self.register_parameter(name, torch.nn.Parameter(torch.zeros(shape)))
        # Constants (non-persistent buffers follow .to()/.double() but stay out of state_dict).
        eye = torch.eye(d)
        self.register_buffer("_eye", eye, persistent=False)
        self.register_buffer("_seed_a", eye[:, None, : self._da].clone(), persistent=False)
        self.register_buffer("_seed_b", eye[:, None, self._da:].clone(), persistent=False)
        self.register_buffer("_bound_t", torch.tensor(self.scale_bound), persistent=False)
        # Odd flows at batch 1: inputs (c, -c) and the sums s(c) + s(-c), t(c) - t(-c) (values)
        # and their Jacobians ds/dc(c) - ds/dc(-c), dt/dc(c) + dt/dc(-c), as tiny matrices.
        self.register_buffer("_pm", torch.tensor([[1.0], [-1.0]]), persistent=False)
        # (the s row of P also applies the 1 / scale_bound of tanh(raw / scale_bound))
        inv = 1.0 / self.scale_bound
        self.register_buffer("_P", torch.tensor([[[inv, inv]], [[1.0, -1.0]]]), persistent=False)
        self.register_buffer("_Pm", torch.tensor([[[1.0, -1.0]], [[1.0, 1.0]]]), persistent=False)
        self.register_buffer("_inv_bound_t", torch.tensor(1.0 / self.scale_bound),
                             persistent=False)
        self.register_buffer("_sgn", torch.tensor([1.0, -1.0]).view(2, 1, 1), persistent=False)
        self._np_ok = all(mode < 2 for *_, mode in self._plan)
        self._np_eye = (np.eye(d, dtype=np.float32), np.eye(d, dtype=np.float64))
        self._np_cache: tuple[list[int], list[list[np.ndarray | None]]] | None = None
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
                        name.endswith("W3") and self.init == "xavier")
                    if xavier:
                        for net in param:  # one (fan_in, fan_out) matrix per network
                            torch.nn.init.xavier_uniform_(net)

    def num_parameters(self) -> int:
        """Number of trainable scalars."""
        return sum(p.numel() for p in self.parameters())

    def extra_repr(self) -> str:
        return (f"d={self.d}, layers={self.layers}, hidden={self.hidden}, odd={self.odd}, "
                f"init={self.init!r}, scale_bound={self.scale_bound}")

    # ------------------------------------------------------------------ conditioner
    def _conditioner(self, k: int, c: Tensor) -> tuple[Tensor, Tensor | None]:
        """(s, t) of coupling ``k`` at conditioner input ``c`` of shape (N, dc); values only."""
        W1, b1, W2, b2, W3, *b3 = self._plan[k][0](self._parameters)
        n_nets = self._n_nets
        odd = self.odd and self.d > 1
        n = c.shape[0]
        one_odd = odd and n == 1
        if odd:
            c = c * self._pm if one_odd else _cat([c, -c])
        a = _selu(_baddbmm(b1, c.expand(n_nets, -1, c.shape[1]), W1))
        a = _selu(_baddbmm(b2, a, W2))
        if one_odd:  # s̃/bound and t̃ (P applies the signs and 1 / bound)
            out = _bmm(self._P, _bmm(a, W3))
            return _tanh(out[0]) * self._bound_t, out[1]
        out = _bmm(a, W3) if odd else _baddbmm(b3[0], a, W3)
        if odd:
            out = _addcmul(out[:, :n], self._sgn, out[:, n:])
        s = _tanh(out[0] * self._inv_bound_t) * self._bound_t
        return s, (out[1] if n_nets == 2 else None)

    # ------------------------------------------------------------------ public API
    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(phi, jac)`` at ``x`` of shape (..., d): phi (..., d), jac[..., i, j] = ∂φ_i/∂x_j.

        One batched pass, exact, differentiable w.r.t. the parameters and ``x``. For a 2-D input
        ``jac`` is a (non-contiguous) view of the tangent-major result: use ``reshape``, not
        ``view``, on it."""
        d = self.d
        if x.shape[-1] != d:
            raise ConfigError(f"flow input has last dimension {x.shape[-1]}; expected d={d}")
        if self.layers == 0:
            return x, self._eye.to(x.dtype).expand(*x.shape, d)
        if d == 1:
            return self._forward_1d(x)
        couplings = self._couplings
        if (not torch.is_grad_enabled() and self._np_ok and x.numel() <= _NP_MAX_ROWS * d
                and x.device.type == "cpu" and x.dtype == self.c0_W1.dtype
                and self.c0_W1.device.type == "cpu"):
            couplings = self._couplings_np
        if x.dim() == 2:
            phi, jt = couplings(x)
            return phi, jt.permute(1, 2, 0)
        lead = x.shape[:-1]
        phi, jt = couplings(x.reshape(-1, d))
        return phi.reshape(*lead, d), jt.permute(1, 2, 0).reshape(*lead, d, d)

    def _np_params(self) -> list[list[np.ndarray | None]]:
        """Numpy views (shared memory) of the coupling parameters; rebuilt when a parameter's
        storage changes (``.to()``, ``.double()``), in-place updates show through the views."""
        p = self._parameters
        ptrs = [p[name].data_ptr() for names in self._names for name in names]
        cache = self._np_cache
        if cache is None or cache[0] != ptrs:
            views = []
            for names in self._names:
                arrs: list[np.ndarray | None] = [p[name].detach().numpy() for name in names]
                views.append(arrs + [None] * (6 - len(arrs)))
            self._np_cache = cache = (ptrs, views)
        return cache[1]

    def _couplings_np(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`_couplings` without autograd, in numpy (small no-grad batches)."""
        z = x.detach().numpy()
        n, da = z.shape[0], self._da
        odd, inv_b, b = self.odd, 1.0 / self.scale_bound, self.scale_bound
        eye = self._np_eye[z.dtype == np.float64]
        z1, z2 = z[:, :da], z[:, da:]
        JT1, JT2 = eye[:, None, :da], eye[:, None, da:]
        for (W1, b1, W2, b2, W3, b3), (_, _, _, mode) in zip(self._np_params(), self._plan,
                                                              strict=True):
            c = _np_cat([z1, -z1]) if odd else z1
            a1, D1 = _np_selu((c * W1 if mode == 0 else c @ W1) + b1)
            a2, D2 = _np_selu(a1 @ W2 + b2)
            out = a2 @ W3 if b3 is None else a2 @ W3 + b3
            # local Jacobian as in _couplings: forward tangent (mode 0) or reverse cotangent
            M = ((D2 * ((D1 * W1) @ W2)) @ W3 if mode == 0
                 else (D1 * ((D2 * W3.swapaxes(1, 2)) @ W2.swapaxes(1, 2))) @ W1.swapaxes(1, 2))
            if odd:          # s~ = s(c) + s(-c), t~ = t(c) - t(-c); Jacobian signs flip
                raw, t = out[0, :n] + out[0, n:], out[1, :n] - out[1, n:]
                Ms, Mt = M[0, :n] - M[0, n:], M[1, :n] + M[1, n:]
            else:
                raw, t, Ms, Mt = out[0], out[1], M[0], M[1]
            th = _np_tanh(raw * inv_b)
            es = _np_exp(th * b)
            e2 = z2 * es
            C = Mt + (e2 * (1.0 - th * th)) * Ms
            JT2 = es * JT2 + (C * JT1 if mode == 0 else (JT1 * C).sum(-1, keepdims=True))
            z1, z2, JT1, JT2 = e2 + t, z1, JT2, JT1
        return torch.from_numpy(_np_cat([z1, z2], -1)), torch.from_numpy(_np_cat([JT1, JT2], -1))

    def _couplings(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """All couplings on z (n, d): φ (n, d) and the tangent-major Jacobian JT (d, n, d),
        ``JT[j, n, i] = ∂φ_i/∂x_j``. Differentiable (the training path)."""
        if self._np_ok and torch.is_grad_enabled():  # one node, hand-written backward
            p = self._parameters
            return _flow_apply(self, z, *[p[name] for names in self._names for name in names])
        d = self.d
        n = z.shape[0]
        # State: conditioner block z1 (n, d1), transformed block z2 (n, d2), and their Jacobians
        # w.r.t. x in tangent-major layout JT[j, n, i] = ∂z_i/∂x_j: (d, n|1, d1), (d, n|1, d2).
        z1, z2 = z.split_with_sizes(self._split, 1)
        JT1, JT2 = self._seed_a, self._seed_b
        p = self._parameters
        inv_bound, bound = self._inv_bound_t, self._bound_t
        odd, sgn = self.odd, self._sgn
        one_odd = odd and n == 1
        if one_odd:  # combine the ±c halves with one bmm each (fewest kernel calls)
            pm, P, Pm = self._pm, self._P, self._Pm
        for get, dc, do, mode in self._plan:
            if odd:
                W1, b1, W2, b2, W3 = get(p)
                c = z1 * pm if one_odd else _cat([z1, -z1])
            else:
                W1, b1, W2, b2, W3, b3 = get(p)
                c = z1
            # s and t evaluated together: values (2, m, .) with index 0 = s, 1 = t.
            h = _addcmul(b1, c, W1) if dc == 1 else _baddbmm(b1, c.expand(2, -1, dc), W1)
            a1 = _selu(h)
            a2 = _selu(_baddbmm(b2, a1, W2))
            out = _bmm(a2, W3) if odd else _baddbmm(b3, a2, W3)  # (2, m, do): raw s, shift
            # Local Jacobian of the conditioner networks (SELU' from its output a).
            if mode == 0:    # dc == 1, forward mode, one tangent: M = ∂out/∂c, (2, m, do)
                M = _bmm(_elu_bw(_bmm(_dselu(a1) * W1, W2),
                                 _A, _S, 1.0, True, a2), W3)
            elif mode == 1:  # do == 1, reverse mode, one cotangent: M = ∂out/∂c, (2, m, dc)
                R = _dselu(a2) * W3.mT
                R = _elu_bw(_bmm(R, W2.mT), _A, _S, 1.0, True, a1)
                M = _bmm(R, W1.mT)
            else:            # general: dc tangents, (2, dc, m, do)
                M = _local_jacobian(W1, W2, W3, a1, a2, dc, do)
            if odd:
                # s~ = s(c) + s(-c), t~ = t(c) - t(-c). The Jacobians of the -c half are
                # taken w.r.t. their own input, so the chain rule flips their signs.
                if one_odd and mode < 2:   # P also scales raw by 1 / bound
                    out, M = _bmm(P, out), _bmm(Pm, M)
                else:
                    out = _addcmul(out[:, :n], sgn, out[:, n:])
                    M = _addcmul(M[..., :n, :], sgn if mode < 2 else sgn.unsqueeze(-1),
                                 M[..., n:, :], value=-1.0)
            raw, t, Ms, Mt = out[0], out[1], M[0], M[1]
            th = _tanh(raw if one_odd and mode < 2 else raw * inv_bound)
            es = _exp(th * bound)                      # exp(s), s = bound tanh(raw / bound)
            e2 = z2 * es
            z2 = e2 + t
            q = _tanh_bw(e2, th)                       # ∂z_b'/∂raw = z_b exp(s) (1 - tanh²)
            C = _addcmul(Mt, q, Ms)                    # ∂z_b'/∂c
            if mode == 0:    # C (n, do)
                JT2 = _addcmul(es * JT2, C, JT1)
            elif mode == 1:  # C (n, dc)
                JT2 = _addcmul((JT1 * C).sum(-1, keepdim=True), es, JT2)
            else:            # C (dc, n, do)
                JT2 = es * JT2 + _bmm(JT1.expand(d, n, dc).transpose(0, 1),
                                      C.transpose(0, 1)).transpose(0, 1)
            z1, z2, JT1, JT2 = z2, z1, JT2, JT1        # swap roles for the next coupling
        # An even number of couplings: z1 is the first block again.
        return _cat([z1, z2], -1), _cat([JT1, JT2], -1)

    def phi(self, x: Tensor) -> Tensor:
        """φ(x) only (no Jacobian), x of shape (..., d)."""
        d = self.d
        if x.shape[-1] != d:
            raise ConfigError(f"flow input has last dimension {x.shape[-1]}; expected d={d}")
        if self.layers == 0:
            return x
        if d == 1:
            a, b = self._affine_1d(x)
            return x * a + b
        lead = x.shape[:-1]
        z1, z2 = x.reshape(-1, d).split_with_sizes(self._split, 1)
        for k in range(len(self._sizes)):
            s, t = self._conditioner(k, z1)
            z1, z2 = z2 * _exp(s) + t, z1
        return _cat([z1, z2], -1).reshape(*lead, d)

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
        lead = y.shape[:-1]
        z1, z2 = y.reshape(-1, d).split_with_sizes(self._split, 1)
        for k in reversed(range(len(self._sizes))):
            # After coupling k: z1 = transformed block, z2 = its conditioner.
            s, t = self._conditioner(k, z2)
            z1, z2 = z2, (z1 - t) * _exp(-s)
        return _cat([z1, z2], -1).reshape(*lead, d)

    # ------------------------------------------------------------------ d = 1
    def _affine_1d(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """For d = 1, φ(x) = a·x + b: the couplings are affine maps with constant conditioners."""
        c = torch.ones(1, 1, dtype=x.dtype, device=x.device)
        a = torch.ones(1, dtype=x.dtype, device=x.device)
        b = torch.zeros(1, dtype=x.dtype, device=x.device)
        for k in range(len(self._sizes)):
            s, t = self._conditioner(k, c)
            es = _exp(s.reshape(1))
            a = a * es
            b = b * es + (t.reshape(1) if t is not None else 0.0)
        return a, b

    def _forward_1d(self, x: Tensor) -> tuple[Tensor, Tensor]:
        a, b = self._affine_1d(x)
        return x * a + b, a.expand(*x.shape, 1)

"""Numba kernels of the flow φ, the fast path of :class:`cnfctl.core.flows.Flow`
(docs/method.md, The flow).

The reference implementation is the eager torch code of :mod:`cnfctl.core.flows`; these kernels
compute the same numbers (tests/test_flows.py runs every numerical test on both paths):

    z_b' = z_b ⊙ exp(s(z_a)) + t(z_a),   s = b · tanh(raw / b),
    odd flow:  s̃(z) = s(z) + s(−z),  t̃(z) = t(z) − t(−z),

with the Jacobian carried through the couplings, ``J ← [[I, 0], [C, diag(exp(s))]] J`` for the
coupling's block ``C = ∂z_b'/∂z_a = diag(z_b ⊙ exp(s) ⊙ (1 − tanh²)) ∂raw/∂z_a + ∂t/∂z_a``; the
local Jacobians ``∂raw/∂z_a``, ``∂t/∂z_a`` of the conditioner networks are carried by forward
tangents (one per conditioner input) through their two SELU layers.

Two layouts, both for a flat parameter vector ``w`` laid out as the flow's parameters (coupling
``k``: ``W1 (2, dc, h)``, ``b1 (2, h)``, ``W2 (2, h, h)``, ``b2 (2, h)``, ``W3 (2, h, do)``, and
``b3 (2, do)`` unless the flow is odd; index 0 of the leading axis is ``s``, 1 is ``t``):

- **rows** (:func:`flow_rows`, :func:`flow_row`): one row at a time, vectors over the hidden units;
  each row may have its own parameter set (row ``r`` uses ``w[r // rows_per_set]``). The control
  loop at small batches (no grad), and the **population** kernels (:func:`population_cnf`,
  :func:`population_mlp`): the mean actions of parameter-space search, one parameter set per row
  (:class:`cnfctl.learners.search.population.PopulationMean`).
- **lanes** (:func:`flow_lanes_forward`, :func:`flow_lanes_backward`): chunks of :data:`LANES` rows
  that share the parameters, vectors over the rows (every loop over lanes is the innermost one).
  Training: the forward pass records a tape of every chunk (:func:`tapes`; the caller keeps and
  reuses the buffers: a fresh one costs a page fault per 4 KB), and the backward runs the
  couplings in reverse on it, back-propagating upstream gradients of φ and J to
  ``x`` and to every parameter. Also the no-grad path for larger batches.

Compile-time width: every kernel takes ``hw``, a tuple of ``hidden`` zeros. Its length is a constant
of the compiled code, so the loops over the hidden units unroll; ``h`` (the same number as an
ordinary integer) bounds the loops that LLVM vectorizes. Nothing is compiled at import: each kernel
compiles on its first call for its argument types and hidden width (``cache=True``: later processes
load it from ``cnfctl/core/__pycache__``; numba checks this file's timestamp only, which is why all
kernels live in it). Measured on this project's 2-core Xeon (busy: load average ~9) with an empty
cache, hidden 16: float32 rows 11 s, lanes forward 21 s, lanes backward 7 s; float64 5 s, 13 s, 15
s; population 7 s. Loading them from the cache takes about 1 s in all.

Arithmetic: in the data's dtype (float32 or float64) with fused multiply-adds; ``exp`` is
:func:`_exp_nonpos` (a table and a polynomial, so that the loops vectorize; with libm's exp they
would not), the log-scale's ``tanh`` and ``exp`` are evaluated in float64. Parameter gradients
are summed per chunk in the data's dtype and accumulated in float64.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, types
from numba.extending import overload

Array = np.ndarray

__all__ = [
    "ACTIVATION_CODES",
    "LANES",
    "flow_lanes_backward",
    "flow_lanes_forward",
    "flow_row",
    "flow_rows",
    "population_cnf",
    "tapes",
    "population_mlp",
]

#: Rows per chunk of the lane kernels (vectors over rows).
LANES = 256

_ALPHA = 1.6732632423543772848170429916717
_LAMBDA = 1.0507009873554804934193349852946
_LA = _ALPHA * _LAMBDA
# Contracted multiply-adds, no assumptions about inf/nan (the reductions over lanes, which need
# reassociation to vectorize, have their own flags).
_FM = {"contract"}
_JIT = {"cache": True, "fastmath": _FM, "nogil": True}
_INLINE = {**_JIT, "inline": "always"}


# --------------------------------------------------------------------------- scalar helpers
# exp(-k/8) for the range reduction of _exp_nonpos, k = 0 .. 320 (float64) / 0 .. 192 (float32).
_EXP_TABLE64 = np.exp(-np.arange(321) / 8.0)
_EXP_TABLE32 = _EXP_TABLE64[:193].astype(np.float32)


def _exp_nonpos(x: float) -> float:
    """``exp(x)`` for ``x <= 0`` in ``x``'s dtype, vectorizable (a table of ``e^(-k/8)`` times a
    Taylor polynomial at ``x + k/8`` in (−1/8, 0]; 1 ulp in float64, 2 in float32). Arguments
    below −40 (float64) or −24 (float32) are taken as that bound: only used where an absolute error
    of ``e^-40`` (``e^-24``) is negligible."""
    raise NotImplementedError("compiled only (numba overload)")


@overload(_exp_nonpos, inline="always", jit_options=_JIT)
def _exp_nonpos_impl(x):  # the typing and implementation signatures must match: no annotations
    if x == types.float32:
        one, lo, table = np.float32(1.0), np.float32(-24.0), _EXP_TABLE32

        def exp32(x):
            x = max(x, lo)
            k = int(x * np.float32(-8.0))
            r = x + np.float32(k) * np.float32(0.125)
            p = np.float32(1.0 / 120.0)
            p = p * r + np.float32(1.0 / 24.0)
            p = p * r + np.float32(1.0 / 6.0)
            p = p * r + np.float32(0.5)
            p = p * r + one
            p = p * r + one
            return p * table[k]

        return exp32
    table64 = _EXP_TABLE64

    def exp64(x):
        x = max(np.float64(x), -40.0)
        k = int(x * -8.0)
        r = x + k * 0.125
        p = 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        return p * table64[k]

    return exp64


@njit(**_INLINE)
def _selu(h: float) -> tuple[float, float]:
    """``(SELU(h), SELU'(h))`` in ``h``'s dtype; SELU'(0) = λα as torch's."""
    dt = type(h)
    e = dt(_LA * _exp_nonpos(min(h, dt(0.0))))
    if h > 0:
        return dt(_LAMBDA) * h, dt(_LAMBDA)
    return e - dt(_LA), e


@njit(**_INLINE)
def _dselu2(a: float, dsig: float) -> float:
    """SELU''(h) from ``a = SELU(h)`` and ``dsig = SELU'(h)``: ``dsig`` where h < 0, else 0 (torch's
    double backward of selu also takes 0 at the kink)."""
    return dsig if a < 0 else type(dsig)(0.0)


@njit(**_INLINE)
def _log_scale(raw: float, bound: float) -> tuple[float, float]:
    """``(tanh(raw / b), exp(b tanh(raw / b)))`` in ``raw``'s dtype (computed in float64 through
    :func:`_exp_nonpos`)."""
    dt = type(raw)
    y = np.float64(raw) / bound
    t = _exp_nonpos(-2.0 * abs(y))
    th = (1.0 - t) / (1.0 + t)
    th = th if y >= 0 else -th
    e = _exp_nonpos(-0.5 * bound * abs(th))  # |s| <= bound <= 80: exp(s) = exp(s / 2)²
    es = e * e if th <= 0 else 1.0 / (e * e)
    return dt(th), dt(es)


@njit(**_INLINE)
def _blocks(k: int, d: int) -> tuple[int, int, int, int]:
    """``(c0, dc, t0, do)`` of coupling ``k``: the conditioner block ``z[c0:c0+dc]`` and the
    transformed block ``z[t0:t0+do]`` (even couplings condition on the first ``d // 2``)."""
    da = d // 2
    if k % 2 == 0:
        return 0, da, da, d - da
    return da, d - da, 0, da


@njit(**_INLINE)
def _offsets(k: int, d: int, h: int, has_b3: bool) -> tuple[int, int, int, int, int, int]:
    """Offsets in ``w`` of ``W1, b1, W2, b2, W3, b3`` of coupling ``k`` (see the module doc)."""
    off = 0
    for i in range(k + 1):
        _, dc, _, do = _blocks(i, d)
        oW1 = off
        ob1 = oW1 + 2 * dc * h
        oW2 = ob1 + 2 * h
        ob2 = oW2 + 2 * h * h
        oW3 = ob2 + 2 * h
        ob3 = oW3 + 2 * h * do
        off = ob3 + (2 * do if has_b3 else 0)
    return oW1, ob1, oW2, ob2, oW3, ob3


# --------------------------------------------------------------------------- rows
_RowScratch = namedtuple("_RowScratch", "V Y A2 D2 raw t Ms Mt C")


@njit(**_JIT)
def row_scratch(d: int, h: int, dtype_like: np.ndarray) -> _RowScratch:
    """Work arrays of :func:`flow_row` (allocated once per kernel call)."""
    dt = dtype_like.dtype
    return _RowScratch(
        np.empty((d + 1, h), dt),
        np.empty((d + 1, h), dt),
        np.empty(h, dt),
        np.empty(h, dt),
        np.empty(d, dt),
        np.empty(d, dt),
        np.empty((d, d), dt),
        np.empty((d, d), dt),
        np.empty((d, d), dt),
    )


@njit(**_INLINE)
def _row_network(
    hw: tuple,
    h: int,
    wp: Array,
    k: int,
    net: int,
    d: int,
    odd: bool,
    c: Array,
    sgn: float,
    S: _RowScratch,
) -> None:
    """One conditioner network (``net`` 0 = s, 1 = t) of coupling ``k`` at ``sgn · c`` for one row,
    with ``dc`` forward tangents; adds its output and local Jacobian into ``S.raw/S.Ms`` (s) or
    ``S.t/S.Mt`` (t) with the odd flow's signs."""
    H = len(hw)
    _, dc, _, do = _blocks(k, d)
    oW1, ob1, oW2, ob2, oW3, ob3 = _offsets(k, d, h, not odd)
    W1, b1 = wp[oW1 + net * dc * h :], wp[ob1 + net * h :]
    W2, b2, W3 = wp[oW2 + net * h * h :], wp[ob2 + net * h :], wp[oW3 + net * h * do :]
    V, Y, D = S.V, S.Y, S.D2
    for j in range(h):  # layer 1: V[0] = SELU(h1), V[1 + q] = SELU'(h1) W1[q] (tangents)
        V[0, j] = b1[j]
    for q in range(dc):
        cq = sgn * c[q]
        for j in range(h):
            V[0, j] += cq * W1[q * h + j]
    for j in range(h):
        V[0, j], D[j] = _selu(V[0, j])
    for q in range(dc):
        for j in range(h):
            V[1 + q, j] = D[j] * W1[q * h + j]
    for j in range(h):  # layer 2: Y[v] = W2^T V[v] (+ b2 for the value)
        Y[0, j] = b2[j]
    Y[1 : dc + 1, :h] = 0.0
    for v in range(dc + 1):
        for j in range(h):
            acc = Y[v, j]
            for i in range(H):
                acc += V[v, i] * W2[i * h + j]
            Y[v, j] = acc
    for j in range(h):
        S.A2[j], S.D2[j] = _selu(Y[0, j])
    for q in range(dc):  # tangents after SELU'(h2)
        for j in range(h):
            Y[1 + q, j] *= S.D2[j]
    for o in range(do):  # layer 3: out = W3^T SELU(h2) (+ b3), M[., q] = W3^T Y[1 + q]
        out = _dot(hw, S.A2, W3[o:], do)
        if not odd:
            out += wp[ob3 + net * do + o]
        if net == 0:
            S.raw[o] += out
        else:
            S.t[o] += sgn * out
        for q in range(dc):
            m = _dot(hw, Y[1 + q], W3[o:], do)
            if net == 0:
                S.Ms[o, q] += sgn * m
            else:
                S.Mt[o, q] += m


@njit(**_INLINE)
def _dot(hw: tuple, x: Array, w: Array, stride: int) -> float:
    """``Σ_j x[j] w[j stride]`` for ``j < len(hw)``, in four interleaved partial sums (a shorter
    dependency chain)."""
    H = len(hw)
    a0 = x[0] * w[0] * 0
    a1, a2, a3 = a0, a0, a0
    for j in range(0, H - 3, 4):
        a0 += x[j] * w[j * stride]
        a1 += x[j + 1] * w[(j + 1) * stride]
        a2 += x[j + 2] * w[(j + 2) * stride]
        a3 += x[j + 3] * w[(j + 3) * stride]
    for j in range(H - H % 4, H):
        a0 += x[j] * w[j * stride]
    return (a0 + a1) + (a2 + a3)


@njit(**_JIT)
def flow_row(
    hw: tuple,
    h: int,
    wp: Array,
    d: int,
    n_couplings: int,
    odd: bool,
    bound: float,
    z: Array,
    J: Array,
    S: _RowScratch,
) -> None:
    """φ and J of one row, in place: ``z`` (d) holds x on entry and φ(x) on return, ``J`` (d, d)
    the identity on entry and ∂φ/∂x on return (or ``J0`` to get ``J(x) J0``). ``wp`` is the flat
    parameter vector, ``S`` the :func:`row_scratch`."""
    dt = wp.dtype.type
    c = np.empty(d, wp.dtype)
    for k in range(n_couplings):
        c0, dc, t0, do = _blocks(k, d)
        for q in range(dc):
            c[q] = z[c0 + q]
        S.raw[:do] = 0.0
        S.t[:do] = 0.0
        S.Ms[:do, :dc] = 0.0
        S.Mt[:do, :dc] = 0.0
        for net in range(2):
            for si in range(2 if odd else 1):
                _row_network(hw, h, wp, k, net, d, odd, c, dt(1.0) if si == 0 else dt(-1.0), S)
        for o in range(do):  # the coupling: z_b' = z_b exp(s) + t, J_b' = exp(s) J_b + C J_a
            th, es = _log_scale(S.raw[o], bound)
            e2 = z[t0 + o] * es
            u = e2 * (dt(1.0) - th * th)
            for q in range(dc):
                S.C[o, q] = S.Mt[o, q] + u * S.Ms[o, q]
            z[t0 + o] = e2 + S.t[o]
            for j in range(d):
                acc = es * J[t0 + o, j]
                for q in range(dc):
                    acc += S.C[o, q] * J[c0 + q, j]
                J[t0 + o, j] = acc


@njit(**_JIT)
def flow_rows(
    hw: tuple,
    h: int,
    w: Array,
    rows_per_set: int,
    x: Array,
    n_couplings: int,
    odd: bool,
    bound: float,
) -> tuple[Array, Array]:
    """``(φ (N, d), J (N, d, d))`` at ``x`` (N, d); row ``r`` uses the parameter set
    ``w[r // rows_per_set]`` of ``w`` (P, n_params)."""
    N, d = x.shape
    phi = np.empty((N, d), w.dtype)
    jac = np.zeros((N, d, d), w.dtype)
    S = row_scratch(d, h, w)
    for r in range(N):
        for i in range(d):
            phi[r, i] = x[r, i]
            jac[r, i, i] = 1.0
        flow_row(hw, h, w[r // rows_per_set], d, n_couplings, odd, bound, phi[r], jac[r], S)
    return phi, jac


# --------------------------------------------------------------------------- lanes
# Arrays of the lane kernels end with the lane axis (L = LANES rows of the batch); every loop over
# lanes is the innermost one, with only unrolled (length len(hw)) or no loops inside, so that it
# vectorizes. Local Jacobians are tangent-major: M[q, o] = ∂out_o/∂c_q.
#
# Tape, per coupling k: the input state Z (d, L), JJ (d, d, L) [JJ[i, j] = ∂z_i/∂x_j], tanh and
# exp of the log-scale TH, ES (do, L), the blocks MS = ∂raw/∂z_a and C = ∂z_b'/∂z_a (dc, do, L);
# per (k, net, sign): the SELU outputs of both layers A1, A2 (h, L) (their derivatives follow from
# them, :func:`_dselu_of`) and the layer-2 tangents U2 (dc, h, L) before SELU'.
_Tape = namedtuple("_Tape", "Z JJ TH ES MS C A1 A2 U2")
# Work arrays: coupling sums raw, t, u (m, L), Mt (m, m, L); SELU' of both layers D1, D2 (h, L);
# scratch S (m, h, L); backward: gA, gB (h, L), gU, gT (m, h, L), g_raw, g_t, g_u, g_es, g_c
# (m, L), g_Ms, g_Mt (m, m, L).
_Work = namedtuple("_Work", "raw t u Mt D1 D2 S gA gB gU gT g_raw g_t g_u g_es g_c g_Ms g_Mt")


@njit(**_JIT)
def tapes(n_chunks: int, d: int, h: int, n_couplings: int, n_signs: int, like: np.ndarray) -> _Tape:
    """Tape buffers for ``n_chunks`` chunks of :data:`LANES` rows (a leading chunk axis on every
    array of :data:`_Tape`), in ``like``'s dtype; about ``(d + d² + 3 m + 2 m² + 2 n_signs (2 + dc)
    h)`` values per row and coupling (~4 KB per row in float32 for the 2 x 16 odd flow in R^3)."""
    dt, L, m, nc = like.dtype, LANES, d - d // 2, n_couplings
    nets = (n_chunks, nc, 2, n_signs, h, L)
    return _Tape(
        np.empty((n_chunks, nc, d, L), dt),
        np.empty((n_chunks, nc, d, d, L), dt),
        np.empty((n_chunks, nc, m, L), dt),
        np.empty((n_chunks, nc, m, L), dt),
        np.empty((n_chunks, nc, m, m, L), dt),
        np.empty((n_chunks, nc, m, m, L), dt),
        np.empty(nets, dt),
        np.empty(nets, dt),
        np.empty((n_chunks, nc, 2, n_signs, m, h, L), dt),
    )


@njit(**_JIT)
def _chunk(B: _Tape, c: int) -> _Tape:
    """Chunk ``c``'s tape (views) of :func:`_tapes`."""
    return _Tape(
        B.Z[c],
        B.JJ[c],
        B.TH[c],
        B.ES[c],
        B.MS[c],
        B.C[c],
        B.A1[c],
        B.A2[c],
        B.U2[c],
    )


@njit(**_JIT)
def _work(d: int, h: int, like: np.ndarray) -> _Work:
    dt, L, m = like.dtype, LANES, d - d // 2
    return _Work(
        np.empty((m, L), dt),
        np.empty((m, L), dt),
        np.empty((m, L), dt),
        np.empty((m, m, L), dt),
        np.empty((h, L), dt),
        np.empty((h, L), dt),
        np.empty((m, h, L), dt),
        np.empty((h, L), dt),
        np.empty((h, L), dt),
        np.empty((m, h, L), dt),
        np.empty((m, h, L), dt),
        np.empty((m, L), dt),
        np.empty((m, L), dt),
        np.empty((m, L), dt),
        np.empty((m, L), dt),
        np.empty((m, L), dt),
        np.empty((m, m, L), dt),
        np.empty((m, m, L), dt),
    )


@njit(**_JIT)
def _mv(
    hw: tuple,
    X: Array,
    W: Array,
    s_in: int,
    s_out: int,
    n_out: int,
    Y: Array,
    nl: int,
    scale: float,
) -> None:
    """``Y[o] += scale Σ_i W[i s_in + o s_out] X[i]`` for ``i < len(hw)`` (unrolled), ``o < n_out``:
    a product with a ``len(hw)``-long reduction, per lane."""
    H = len(hw)
    for o in range(n_out):
        for n in range(nl):
            acc = X[0, n] * W[o * s_out]
            for i in range(1, H):
                acc += X[i, n] * W[i * s_in + o * s_out]
            Y[o, n] += scale * acc


@njit(**_JIT)
def _axpy(
    X: Array,
    W: Array,
    s_in: int,
    s_out: int,
    n_in: int,
    n_out: int,
    Y: Array,
    nl: int,
    scale: float,
) -> None:
    """``Y[o] += scale Σ_i W[i s_in + o s_out] X[i]`` for a short reduction ``i < n_in``."""
    for i in range(n_in):
        for o in range(n_out):
            wv = scale * W[i * s_in + o * s_out]
            for n in range(nl):
                Y[o, n] += wv * X[i, n]


@njit(cache=True, fastmath={"contract", "reassoc"}, nogil=True)
def _outer(
    X: Array, n_i: int, Y: Array, n_j: int, stride: int, G: Array, nl: int, scale: float
) -> None:
    """``G[i stride + j] += scale Σ_n X[i, n] Y[j, n]`` (a parameter gradient): the sum over a
    chunk's lanes in the data's dtype, the running total ``G`` in float64."""
    zero = X.dtype.type(0.0)
    for i in range(n_i):
        for j in range(n_j):
            acc = zero
            for n in range(nl):
                acc += X[i, n] * Y[j, n]
            G[i * stride + j] += scale * np.float64(acc)


@njit(cache=True, fastmath={"contract", "reassoc"}, nogil=True)
def _lane_total(X: Array, nl: int) -> float:
    """``Σ_n X[n]`` over the first ``nl`` lanes (as a float64)."""
    acc = X.dtype.type(0.0)
    for n in range(nl):
        acc += X[n]
    return np.float64(acc)


@njit(**_JIT)
def _selu_lanes(X: Array, D: Array, h: int, nl: int) -> None:
    """In place ``X <- SELU(X)``, ``D <- SELU'(X)`` (h, L)."""
    for j in range(h):
        for n in range(nl):
            X[j, n], D[j, n] = _selu(X[j, n])


@njit(**_JIT)
def _dselu_of(A: Array, D: Array, h: int, nl: int) -> None:
    """``D <- SELU'(h)`` (h, L) from ``A = SELU(h)``: ``λ`` where ``a > 0``, else ``a + λα``
    (``= λα e^h``)."""
    dt = A.dtype.type
    lam, la = dt(_LAMBDA), dt(_LA)
    for j in range(h):
        for n in range(nl):
            a = A[j, n]
            D[j, n] = lam if a > 0 else a + la


@njit(**_JIT)
def _scale_rows(X: Array, D: Array, W: Array, h: int, nl: int) -> None:
    """``X[i] = D[i] W[i]`` (h, L): a tangent ``SELU'(h1) ⊙ W1[q]`` (``W = w[W1 + q h:]``)."""
    for i in range(h):
        wv = W[i]
        for k in range(nl):
            X[i, k] = D[i, k] * wv


@njit(**_JIT)
def _lane_network(
    hw: tuple,
    h: int,
    w: Array,
    k: int,
    net: int,
    si: int,
    d: int,
    odd: bool,
    nl: int,
    T: _Tape,
    out: Array,
    M: Array,
    V: _Work,
) -> None:
    """One conditioner network (``net`` 0 = s, 1 = t) of coupling ``k`` on a chunk (``nl`` lanes)
    at ``±z_a`` (sign index ``si``), with ``dc`` forward tangents: records its layers in the tape
    ``T`` and adds its output into ``out`` (do, L) and its local Jacobian into ``M`` (dc, do, L)
    with the odd flow's signs (s: +out, ±M; t: ±out, +M)."""
    dt = w.dtype.type
    sgn = dt(1.0) if si == 0 else dt(-1.0)
    one = dt(1.0)
    c0, dc, _, do = _blocks(k, d)
    oW1, ob1, oW2, ob2, oW3, ob3 = _offsets(k, d, h, not odd)
    W1, b1 = w[oW1 + net * dc * h :], w[ob1 + net * h :]
    W2, b2, W3 = w[oW2 + net * h * h :], w[ob2 + net * h :], w[oW3 + net * h * do :]
    A1, A2, U2 = T.A1[k, net, si], T.A2[k, net, si], T.U2[k, net, si]
    D1, D2, S = V.D1, V.D2, V.S
    for j in range(h):  # layer 1: h1 = b1 + W1^T (±z_a)
        A1[j, :nl] = b1[j]
    _axpy(T.Z[k, c0:], W1, h, 1, dc, h, A1, nl, sgn)
    _selu_lanes(A1, D1, h, nl)
    for j in range(h):  # layer 2: h2 = b2 + W2^T a1, tangents U2[q] = W2^T (D1 ⊙ W1[q])
        A2[j, :nl] = b2[j]
    _mv(hw, A1, W2, h, 1, h, A2, nl, one)
    _selu_lanes(A2, D2, h, nl)
    for q in range(dc):
        _scale_rows(S[q], D1, W1[q * h :], h, nl)
        U2[q, :, :nl] = 0.0
        _mv(hw, S[q], W2, h, 1, h, U2[q], nl, one)
    so = sgn if net == 1 else one  # t~ = t(z) - t(-z)
    sm = sgn if net == 0 else one  # ds~/dz = s'(z) - s'(-z)
    if not odd:
        for o in range(do):
            out[o, :nl] += w[ob3 + net * do + o]
    _mv(hw, A2, W3, do, 1, do, out, nl, so)  # layer 3: out = W3^T a2 (+ b3)
    for q in range(dc):  # M[q] = W3^T (D2 ⊙ U2[q])
        for j in range(h):
            for n in range(nl):
                S[0, j, n] = D2[j, n] * U2[q, j, n]
        _mv(hw, S[0], W3, do, 1, do, M[q], nl, sm)


@njit(**_JIT)
def _lane_forward(
    hw: tuple,
    h: int,
    w: Array,
    d: int,
    n_couplings: int,
    odd: bool,
    bound: float,
    Z: Array,
    JJ: Array,
    nl: int,
    T: _Tape,
    V: _Work,
) -> None:
    """All couplings on a chunk in place (``Z`` (d, L) x -> φ, ``JJ`` (d, d, L) I -> J), recording
    the tape ``T`` (``V`` the work arrays)."""
    dt = w.dtype.type
    for k in range(n_couplings):
        c0, dc, t0, do = _blocks(k, d)
        T.Z[k, :, :nl] = Z[:, :nl]
        T.JJ[k, :, :, :nl] = JJ[:, :, :nl]
        Ms, C, TH, ES = T.MS[k], T.C[k], T.TH[k], T.ES[k]
        V.raw[:, :nl] = 0.0
        V.t[:, :nl] = 0.0
        Ms[:, :, :nl] = 0.0
        V.Mt[:, :, :nl] = 0.0
        for net in range(2):
            for si in range(2 if odd else 1):
                out, M = (V.raw, Ms) if net == 0 else (V.t, V.Mt)
                _lane_network(hw, h, w, k, net, si, d, odd, nl, T, out, M, V)
        for o in range(do):  # z_b' = z_b exp(s) + t
            for n in range(nl):
                th, es = _log_scale(V.raw[o, n], bound)
                TH[o, n], ES[o, n] = th, es
                e2 = Z[t0 + o, n] * es
                V.u[o, n] = e2 * (dt(1.0) - th * th)
                Z[t0 + o, n] = e2 + V.t[o, n]
        for q in range(dc):  # C = Mt + u Ms
            for o in range(do):
                for n in range(nl):
                    C[q, o, n] = V.Mt[q, o, n] + V.u[o, n] * Ms[q, o, n]
        for o in range(do):  # J_b' = exp(s) J_b + C J_a
            for j in range(d):
                for n in range(nl):
                    JJ[t0 + o, j, n] *= ES[o, n]
            for q in range(dc):
                for j in range(d):
                    for n in range(nl):
                        JJ[t0 + o, j, n] += C[q, o, n] * JJ[c0 + q, j, n]


@njit(**_JIT)
def _load_chunk(x: Array, start: int, nl: int, Z: Array, JJ: Array) -> None:
    d = x.shape[1]
    JJ[:] = 0.0
    for i in range(d):
        for n in range(nl):
            Z[i, n] = x[start + n, i]
            JJ[i, i, n] = 1.0


@njit(**_JIT)
def flow_lanes_forward(
    hw: tuple, h: int, w: Array, x: Array, n_couplings: int, odd: bool, bound: float, B: _Tape
) -> tuple[Array, Array]:
    """``(φ (N, d), J (N, d, d))`` at ``x`` (N, d) for one parameter vector ``w``, by chunks, into
    the tape ``B`` of :func:`tapes`: with room for every chunk, ``B`` records them all (for
    :func:`flow_lanes_backward`), else it must have one chunk, overwritten chunk after chunk."""
    N, d = x.shape
    n_chunks = (N + LANES - 1) // LANES
    record = B.Z.shape[0] >= n_chunks
    phi = np.empty((N, d), w.dtype)
    jac = np.empty((N, d, d), w.dtype)
    Z = np.empty((d, LANES), w.dtype)
    JJ = np.empty((d, d, LANES), w.dtype)
    V = _work(d, h, w)
    for c in range(n_chunks):
        start = c * LANES
        nl = min(LANES, N - start)
        _load_chunk(x, start, nl, Z, JJ)
        T = _chunk(B, c if record else 0)
        _lane_forward(hw, h, w, d, n_couplings, odd, bound, Z, JJ, nl, T, V)
        for n in range(nl):
            for i in range(d):
                phi[start + n, i] = Z[i, n]
                for j in range(d):
                    jac[start + n, i, j] = JJ[i, j, n]
    return phi, jac


@njit(**_JIT)
def _layer3_backward(
    W3: Array,
    gW3: Array,
    A2: Array,
    D2: Array,
    U2: Array,
    g_out: Array,
    g_M: Array,
    h: int,
    dc: int,
    do: int,
    nl: int,
    so: float,
    sm: float,
    V: _Work,
) -> None:
    """Backward of the output layer ``out = W3^T a2``, ``M[q] = W3^T (D2 ⊙ U2[q])`` (signs ``so``,
    ``sm``): adds into ``gW3`` and leaves ``g_a2`` in ``V.gA``, ``g_D2`` in ``V.gB`` and
    ``g_U2 = D2 ⊙ g_T2`` in ``V.gU``."""
    S, gA, gB, gU = V.S, V.gA, V.gB, V.gU
    gA[:, :nl] = 0.0
    _axpy(g_out, W3, 1, do, do, h, gA, nl, so)  # g_a2
    _outer(A2, h, g_out, do, do, gW3, nl, so)
    gB[:, :nl] = 0.0  # g_D2
    for q in range(dc):
        for j in range(h):
            for n in range(nl):
                S[0, j, n] = D2[j, n] * U2[q, j, n]
        _outer(S[0], h, g_M[q], do, do, gW3, nl, sm)
        gU[q, :, :nl] = 0.0
        _axpy(g_M[q], W3, 1, do, do, h, gU[q], nl, sm)  # g_T2[q]
        for j in range(h):
            for n in range(nl):
                gB[j, n] += U2[q, j, n] * gU[q, j, n]
                gU[q, j, n] *= D2[j, n]  # g_U2[q]


@njit(**_JIT)
def _lane_network_backward(
    hw: tuple,
    h: int,
    w: Array,
    k: int,
    net: int,
    si: int,
    d: int,
    odd: bool,
    nl: int,
    T: _Tape,
    g_out: Array,
    g_M: Array,
    G: Array,
    V: _Work,
) -> None:
    """Vector-Jacobian product of :func:`_lane_network`: from the gradients ``g_out`` (do, L) and
    ``g_M`` (dc, do, L) of its output and local Jacobian (as added, with their signs), adds the
    parameter gradients into ``G`` (float64, n_params) and the input gradient into ``V.g_c``."""
    dt = w.dtype.type
    one = dt(1.0)
    sgn = one if si == 0 else dt(-1.0)
    so = sgn if net == 1 else one
    sm = sgn if net == 0 else one
    c0, dc, _, do = _blocks(k, d)
    oW1, ob1, oW2, ob2, oW3, ob3 = _offsets(k, d, h, not odd)
    W1, W2, W3 = w[oW1 + net * dc * h :], w[oW2 + net * h * h :], w[oW3 + net * h * do :]
    gW1, gb1 = G[oW1 + net * dc * h :], G[ob1 + net * h :]
    gW2, gb2, gW3 = G[oW2 + net * h * h :], G[ob2 + net * h :], G[oW3 + net * h * do :]
    A1, A2, U2 = T.A1[k, net, si], T.A2[k, net, si], T.U2[k, net, si]
    D1, D2 = V.D1, V.D2
    _dselu_of(A1, D1, h, nl)
    _dselu_of(A2, D2, h, nl)
    S, gA, gB, gU, gT = V.S, V.gA, V.gB, V.gU, V.gT
    if not odd:
        for o in range(do):
            G[ob3 + net * do + o] += so * _lane_total(g_out[o], nl)
    _layer3_backward(W3, gW3, A2, D2, U2, g_out, g_M, h, dc, do, nl, so, sm, V)
    for j in range(h):  # g_h2 = SELU'(h2) g_a2 + SELU''(h2) g_D2
        for n in range(nl):
            gA[j, n] = D2[j, n] * gA[j, n] + _dselu2(A2[j, n], D2[j, n]) * gB[j, n]
    # layer 2: h2 = b2 + W2^T a1, U2[q] = W2^T T1[q], T1[q] = D1 ⊙ W1[q]
    _outer(A1, h, gA, h, h, gW2, nl, 1.0)
    for j in range(h):
        gb2[j] += _lane_total(gA[j], nl)
    gB[:, :nl] = 0.0
    _mv(hw, gA, W2, 1, h, h, gB, nl, one)  # g_a1
    for q in range(dc):
        _scale_rows(S[q], D1, W1[q * h :], h, nl)
        _outer(S[q], h, gU[q], h, h, gW2, nl, 1.0)
        gT[q, :, :nl] = 0.0
        _mv(hw, gU[q], W2, 1, h, h, gT[q], nl, one)  # g_T1[q]
        for i in range(h):  # T1[q] = D1 W1[q]: gradients of W1[q] and of D1 (into gA)
            gW1[q * h + i] += _lane_dot(D1[i], gT[q, i], nl)
    S[0, :, :nl] = 0.0  # g_D1 = Σ_q W1[q] ⊙ g_T1[q]
    for q in range(dc):
        for i in range(h):
            wv = W1[q * h + i]
            for n in range(nl):
                S[0, i, n] += wv * gT[q, i, n]
    for i in range(h):
        for n in range(nl):
            gA[i, n] = D1[i, n] * gB[i, n] + _dselu2(A1[i, n], D1[i, n]) * S[0, i, n]  # g_h1
    # layer 1: h1 = b1 + W1^T (±z_a)
    _outer(T.Z[k, c0:], dc, gA, h, h, gW1, nl, sgn)
    for i in range(h):
        gb1[i] += _lane_total(gA[i], nl)
    _mv(hw, gA, W1, 1, h, dc, V.g_c, nl, sgn)


@njit(cache=True, fastmath={"contract", "reassoc"}, nogil=True)
def _lane_dot(X: Array, Y: Array, nl: int) -> float:
    """``Σ_n X[n] Y[n]`` over the first ``nl`` lanes (as a float64)."""
    acc = X.dtype.type(0.0)
    for n in range(nl):
        acc += X[n] * Y[n]
    return np.float64(acc)


@njit(**_JIT)
def _lane_coupling_backward(
    hw: tuple,
    h: int,
    w: Array,
    k: int,
    d: int,
    odd: bool,
    bound: float,
    nl: int,
    T: _Tape,
    gZ: Array,
    gJ: Array,
    G: Array,
    V: _Work,
) -> None:
    """Back-propagates the gradients ``gZ`` (d, L), ``gJ`` (d, d, L) of coupling ``k``'s output
    state to its input state (in place), adding the parameter gradients into ``G``."""
    dt = w.dtype.type
    c0, dc, t0, do = _blocks(k, d)
    Z, JJ, TH, ES, MS, C = T.Z[k], T.JJ[k], T.TH[k], T.ES[k], T.MS[k], T.C[k]
    g_es, g_u, g_Mt, g_Ms = V.g_es, V.g_u, V.g_Mt, V.g_Ms
    # J_b' = es J_b + C J_a: gradients of es and of C (= g_Mt, as C = Mt + u Ms)
    g_es[:, :nl] = 0.0
    g_u[:, :nl] = 0.0
    for o in range(do):
        for j in range(d):
            for n in range(nl):
                g_es[o, n] += gJ[t0 + o, j, n] * JJ[t0 + o, j, n]
        for q in range(dc):
            g_Mt[q, o, :nl] = 0.0
            for j in range(d):
                for n in range(nl):
                    g_Mt[q, o, n] += gJ[t0 + o, j, n] * JJ[c0 + q, j, n]
            for n in range(nl):
                g_u[o, n] += g_Mt[q, o, n] * MS[q, o, n]
    for o in range(do):  # u = e2 (1 - th²), z_b' = e2 + t, e2 = z_b es, es = exp(b th)
        for n in range(nl):
            th, es, z2 = TH[o, n], ES[o, n], Z[t0 + o, n]
            e2 = z2 * es
            uu = dt(1.0) - th * th
            for q in range(dc):
                g_Ms[q, o, n] = e2 * uu * g_Mt[q, o, n]
            gz = gZ[t0 + o, n]
            V.g_t[o, n] = gz
            g_e2 = gz + g_u[o, n] * uu
            g_th = dt(-2.0) * th * e2 * g_u[o, n] + (g_es[o, n] + g_e2 * z2) * es * dt(bound)
            V.g_raw[o, n] = g_th * uu / dt(bound)  # th = tanh(raw / b)
            gZ[t0 + o, n] = g_e2 * es
    for q in range(dc):  # J_a passes through and feeds C J_a
        for o in range(do):
            for j in range(d):
                for n in range(nl):
                    gJ[c0 + q, j, n] += C[q, o, n] * gJ[t0 + o, j, n]
    for o in range(do):
        for j in range(d):
            for n in range(nl):
                gJ[t0 + o, j, n] *= ES[o, n]
    V.g_c[:, :nl] = 0.0
    for net in range(2):
        for si in range(2 if odd else 1):
            g_out, g_M = (V.g_raw, g_Ms) if net == 0 else (V.g_t, g_Mt)
            _lane_network_backward(hw, h, w, k, net, si, d, odd, nl, T, g_out, g_M, G, V)
    for q in range(dc):
        for n in range(nl):
            gZ[c0 + q, n] += V.g_c[q, n]


@njit(**_JIT)
def flow_lanes_backward(
    hw: tuple,
    h: int,
    w: Array,
    g_phi: Array,
    g_jac: Array,
    n_couplings: int,
    odd: bool,
    bound: float,
    B: _Tape,
) -> tuple[Array, Array]:
    """Gradients ``(g_x (N, d), g_w (n_params,))`` of ``Σ g_phi ⊙ φ(x) + Σ g_jac ⊙ J(x)`` for one
    parameter vector ``w``, from the tape ``B`` recorded by :func:`flow_lanes_forward`: per chunk,
    the couplings in reverse."""
    N, d = g_phi.shape
    L = LANES
    g_x = np.empty((N, d), w.dtype)
    G = np.zeros(w.shape[0], np.float64)
    gZ = np.empty((d, L), w.dtype)
    gJ = np.empty((d, d, L), w.dtype)
    V = _work(d, h, w)
    for c in range((N + L - 1) // L):
        start = c * L
        nl = min(L, N - start)
        T = _chunk(B, c)
        for n in range(nl):
            for i in range(d):
                gZ[i, n] = g_phi[start + n, i]
                for j in range(d):
                    gJ[i, j, n] = g_jac[start + n, i, j]
        for k in range(n_couplings - 1, -1, -1):
            _lane_coupling_backward(hw, h, w, k, d, odd, bound, nl, T, gZ, gJ, G, V)
        for n in range(nl):
            for i in range(d):
                g_x[start + n, i] = gZ[i, n]
    return g_x, G.astype(w.dtype)


# --------------------------------------------------------------------------- population
# The mean actions of P candidate parameter vectors, R observations each, one row at a time with
# the candidate's parameters (cnfctl.learners.search.population.PopulationMean): the flow through
# flow_row, the control laws of cnfctl.controllers for two agents (CNF-TI u_{s,p} = −D' ẋ ∓ k J(e)ᵀ
# φ(e), e = p_s − p_p; CNF-N u_i = −D' ẋ_i − k J(x_i)ᵀ (φ(x_i) − φ(x_j))), the length and per-axis
# scales φ(x) = ℓ φ_c(diag(e^a) x / ℓ), flow damping D' = c JᵀJ, the saturation b tanh(u / b); and
# the MLP means. (In this module because numba's cache tracks a kernel's own file only.)
#: Activation codes of :func:`population_mlp`.
ACTIVATION_CODES = {"tanh": 0, "relu": 1, "elu": 2, "selu": 3}


@njit(**_JIT)
def _cnf_flow(
    hw: tuple, h: int, wp: Array, spec: tuple, x: Array, z: Array, J: Array, S: _RowScratch
) -> None:
    """φ (into ``z``) and J (into ``J``) of one candidate's flow at ``x`` (3): ``φ(x) = ℓ φ_c(D x
    / ℓ)`` with the per-axis scale ``D = diag(e^a)``, ``a = b_a tanh(raw / b_a)`` (``wp[:3]``), and
    ``J = J_c D``. ``spec = (n_couplings, odd, bound, length ℓ, axis, b_a)``."""
    n_couplings, odd, bound, length, axis, axis_bound = spec
    d = x.shape[0]
    J[:, :] = 0.0
    for i in range(d):
        s = np.exp(axis_bound * np.tanh(wp[i] / axis_bound)) if axis else 1.0
        z[i] = x[i] * s / length
        J[i, i] = s
    if n_couplings > 0:
        flow_row(hw, h, wp[d if axis else 0 :], d, n_couplings, odd, bound, z, J, S)
    for i in range(d):
        z[i] *= length


@njit(**_JIT)
def _jt_v(J: Array, v: Array, out: Array, scale: float) -> None:
    """``out += scale Jᵀ v``."""
    d = v.shape[0]
    for j in range(d):
        acc = 0.0
        for i in range(d):
            acc += J[i, j] * v[i]
        out[j] += scale * acc


@njit(**_JIT)
def _j_v(J: Array, v: Array, out: Array) -> None:
    """``out = J v``."""
    d = v.shape[0]
    for i in range(d):
        acc = 0.0
        for j in range(d):
            acc += J[i, j] * v[j]
        out[i] = acc


@njit(**_JIT)
def population_cnf(hw: tuple, h: int, W: Array, obs: Array, spec: tuple, law: tuple) -> Array:
    """Forces (P, R, 6) of the CNF means of candidates ``W`` (P, n_params) at ``obs`` (P, R, 12)
    (``[p_s, v_s, p_p, v_p]``). ``spec`` is the flow's (see :func:`_cnf_flow`), ``law = (ti, k, c,
    flow_damping, saturation)``: CNF-TI if ``ti`` else CNF-N, stiffness, the damping per axis
    ``c`` (3,), ``D' = Jᵀ diag(c) J`` or ``diag(c)``, and the saturation ``b`` (``<= 0``: none)."""
    ti, k, c, flow_damping, saturation = law
    P, R = obs.shape[0], obs.shape[1]
    d = 3
    u = np.empty((P, R, 6))
    S = row_scratch(d, h, W)
    zs, zp = np.empty(d), np.empty(d)
    Js, Jp = np.empty((d, d)), np.empty((d, d))
    x, v, tmp = np.empty(d), np.empty(d), np.empty(d)
    for p in range(P):
        wp = W[p]
        for r in range(R):
            o = obs[p, r]
            us, up = u[p, r, :3], u[p, r, 3:]
            if ti:  # u_{s,p} = −D' ẋ ∓ k J(e)ᵀ φ(e), one flow evaluation at e = p_s − p_p
                for i in range(d):
                    x[i] = o[i] - o[6 + i]
                _cnf_flow(hw, h, wp, spec, x, zs, Js, S)
                Jp[:, :] = Js
                zp[:] = -zs
            else:  # the flow at both agents; w_i = k (φ(x_i) − φ(x_j))
                _cnf_flow(hw, h, wp, spec, o[0:3], zs, Js, S)
                _cnf_flow(hw, h, wp, spec, o[6:9], zp, Jp, S)
                for i in range(d):
                    zs[i], zp[i] = zs[i] - zp[i], zp[i] - zs[i]
            for agent in range(2):
                J, f, ui = (Js, zs, us) if agent == 0 else (Jp, zp, up)
                vel = o[3:6] if agent == 0 else o[9:12]
                for i in range(d):
                    v[i] = vel[i]
                    x[i] = k * f[i]
                ui[:] = 0.0
                if flow_damping:  # u_i = −Jᵀ (c J ẋ_i + k w_i)
                    _j_v(J, v, tmp)
                    for i in range(d):
                        x[i] += c[i] * tmp[i]
                    _jt_v(J, x, ui, -1.0)
                else:  # u_i = −c ẋ_i − k Jᵀ w_i
                    _jt_v(J, x, ui, -1.0)
                    for i in range(d):
                        ui[i] -= c[i] * v[i]
            if saturation > 0:
                for i in range(6):
                    u[p, r, i] = saturation * np.tanh(u[p, r, i] / saturation)
    return u


@njit(**_JIT)
def _activate(a: Array, n: int, code: int) -> None:
    """``a[:n] <- act(a[:n])`` in place (tanh through :func:`_exp_nonpos`, so that it vectorizes:
    ``tanh x = sign(x) (1 − e^{−2|x|}) / (1 + e^{−2|x|})``)."""
    for j in range(n):
        x = a[j]
        if code == 0:
            t = _exp_nonpos(-2.0 * abs(x))
            y = (1.0 - t) / (1.0 + t)
            a[j] = y if x >= 0 else -y
        elif code == 1:
            a[j] = max(x, 0.0)
        elif code == 2:
            a[j] = x if x > 0 else np.expm1(x)
        else:
            a[j] = _LAMBDA * x if x > 0 else (_ALPHA * _LAMBDA) * np.expm1(x)


@njit(cache=True, fastmath={"contract", "reassoc"}, nogil=True)
def population_mlp(W: Array, obs: Array, widths: Array, code: int) -> Array:
    """Outputs (P, R, widths[-1]) of the MLP means of candidates ``W`` (P, n_params) at ``obs``
    (P, R, widths[0]): layers ``i`` with weight (widths[i + 1], widths[i]) and bias, in that order
    in ``W``, the activation ``code`` (:data:`ACTIVATION_CODES`) between them."""
    P, R = obs.shape[0], obs.shape[1]
    n_layers = widths.shape[0] - 1
    wmax = widths.max()
    out = np.empty((P, R, widths[-1]))
    a, b = np.empty(wmax), np.empty(wmax)
    for p in range(P):
        wp = W[p]
        for r in range(R):
            for i in range(widths[0]):
                a[i] = obs[p, r, i]
            off = 0
            for layer in range(n_layers):
                n_in, n_out = widths[layer], widths[layer + 1]
                ob = off + n_out * n_in
                for j in range(n_out):
                    acc = wp[ob + j]
                    for i in range(n_in):
                        acc += wp[off + j * n_in + i] * a[i]
                    b[j] = acc
                if layer < n_layers - 1:
                    _activate(b, n_out, code)
                off = ob + n_out
                a, b = b, a
            for j in range(widths[-1]):
                out[p, r, j] = a[j]
    return out

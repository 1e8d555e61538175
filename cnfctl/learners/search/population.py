"""The policies' mean actions for a *population* of parameter vectors, in one batched call.

Parameter-space search (:mod:`cnfctl.learners.search.ars`) evaluates many perturbed copies of one
policy at once: candidate ``p`` has its own parameter vector ``w[p]`` and drives its own
environments. :class:`PopulationMean` computes every candidate's mean action in one call (no
torch), from

- the policy's mean module (:class:`~cnfctl.learners.policies.means.CNFMean` or the MLP mean of
  :class:`~cnfctl.learners.policies.means.MLPMean`), read once for its structure (flow depth, odd or
  not, per-axis scale, gains, damping kind, saturation);
- ``w`` (P, n_params): candidate parameter vectors laid out as
  ``torch.nn.utils.parameters_to_vector(mean.parameters())``;
- ``obs`` (P, R, 12): R observations per candidate.

It returns ``(P, R, 6)`` forces, the same numbers the torch module computes with
``w[p]`` loaded (``tests/test_population.py`` checks every policy kind and flow variant against
it, in float64 to 1e-10, on both paths).

Two paths, selected with :func:`cnfctl.core.flows.set_kernels` like the flow's: the numba kernels of
:mod:`cnfctl.core.flow_kernels` (default; one row at a time, each with its candidate's
parameters), and the reference below, batched numpy operations over all candidates.

The flow arithmetic is that of :class:`cnfctl.flows.Flow` (docs/method.md, "The flow"): per
coupling ``z_b' = z_b ⊙ exp(s(z_a)) + t(z_a)`` with ``s = b tanh(raw / b)``, for the odd flow
``s̃(z) = s(z) + s(−z)``, ``t̃(z) = t(z) − t(−z)``; the Jacobian is carried along with forward
tangents through the conditioner networks. The control laws are those of
:mod:`cnfctl.controllers` for two agents: CNF-TI ``u_{s,p} = −D' ẋ ∓ k J(e)ᵀ φ(e)`` with
``e = p_s − p_p``, CNF-N ``u_i = −D' ẋ_i − k J(x_i)ᵀ (φ(x_i) − φ(x_j))``.

>>> import numpy as np, torch
>>> from cnfctl.learners.policies.means import build_cnf_mean
>>> mean = build_cnf_mean("cnf_ti", flow_layers=0, stiffness=100.0, damping=10.0)
>>> pop = PopulationMean(mean)
>>> obs = np.zeros((1, 1, 12)); obs[0, 0, 6] = -0.1          # the peg 10 cm from the socket
>>> pop(np.zeros((1, pop.n_params)), obs)[0, 0]                 # linear consensus, k = 100
array([-10.,   0.,   0.,  10.,   0.,   0.])
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cnfctl.core.flows import kernels_enabled
from cnfctl.learners.policies.means import reorder_axes

__all__ = ["PopulationMean"]

_SELU_ALPHA = 1.6732632423543772848170429916717
_SELU_SCALE = 1.0507009873554804934193349852946


def _selu(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SELU(h) and SELU'(h)."""
    neg = np.minimum(h, 0.0)
    e = np.expm1(neg)
    a = _SELU_SCALE * (h - neg) + (_SELU_SCALE * _SELU_ALPHA) * e
    da = np.where(h > 0.0, _SELU_SCALE, (_SELU_SCALE * _SELU_ALPHA) * (e + 1.0))
    return a, da


_ACTIVATIONS = {
    "tanh": np.tanh,
    "relu": lambda h: np.maximum(h, 0.0),
    "elu": lambda h: np.where(h > 0.0, h, np.expm1(np.minimum(h, 0.0))),
    "selu": lambda h: _selu(h)[0],
}


class PopulationMean:
    """Mean actions of ``P`` parameter vectors of one policy, batched (see the module doc).

    ``mean`` is the torch module whose parameters the vectors lay out; only its structure and
    constants are read (its own parameter values are not used).
    """

    def __init__(self, mean: Any, searched: list[str] | None = None) -> None:
        params = dict(mean.named_parameters())
        names = list(params) if searched is None else list(searched)
        self.layout = [(name, tuple(params[name].shape)) for name in names]
        self.n_params = sum(math.prod(s) for _, s in self.layout)
        #: parameters that are not searched: their values, the same for every candidate
        self.fixed = {
            n: p.detach().double().numpy().copy() for n, p in params.items() if n not in names
        }
        self._full_layout(params, names)
        self.kind = getattr(mean, "kind", "mlp")
        if self.kind == "mlp":
            self.activation = mean.activation_name
            self.n_layers = len(mean.layers)
            widths = [mean.layers[0].in_features] + [layer.out_features for layer in mean.layers]
            self.widths = np.array(widths, dtype=np.int64)
            return
        from cnfctl.core.axis_scale import AxisScaledFlow, LengthScaledFlow

        flow, prefix = mean.flow, "flow."
        self.length = 1.0
        if isinstance(flow, LengthScaledFlow):  # φ(x) = ℓ φ_c(x / ℓ)
            self.length, flow, prefix = flow.length, flow.flow, prefix + "flow."
        self.axis_scale = isinstance(flow, AxisScaledFlow)  # φ_c(diag(e^a) x)
        self.axis_bound = float(getattr(flow, "bound", 0.0))
        self.axis_key = prefix + AxisScaledFlow.SCALE
        inner = flow.flow if self.axis_scale else flow
        self.prefix = prefix + "flow." if self.axis_scale else prefix
        self.layers = int(inner.layers)
        self.odd = bool(inner.odd)
        self.bound = float(getattr(inner, "scale_bound", 1.0))
        self.d = int(inner.d)
        self.split = inner.d // 2
        self.n_couplings = 2 * self.layers
        self.stiffness = float(mean.stiffness)
        self.damping_kind = mean.damping_kind
        self.saturation = mean.saturation
        self.perm, self.inverse_perm = mean.perm, mean.inverse_perm  # flow.order (F6)
        #: the damping per flow axis: c on each, or controller.axis_damping on the flow's axes
        axes = mean.axis_damping or [float(mean.damping)] * 3
        self.damping = np.array([axes[i] for i in self.perm or range(3)], dtype=np.float64)
        self.hidden = int(getattr(inner, "hidden", 1))

    def _full_layout(self, params: dict[str, Any], names: list[str]) -> None:
        """For the kernels, which read every parameter: the full vector of the fixed values
        (``base``) and the positions in it of the searched entries (``None``: all searched)."""
        if not self.fixed:
            self.base, self.index = None, None
            return
        pos, i = {}, 0
        for name, param in params.items():
            pos[name] = np.arange(i, i + param.numel())
            i += param.numel()
        self.base = np.concatenate(
            [p.detach().double().numpy().reshape(-1) for p in params.values()]
        )
        self.index = np.concatenate([pos[n] for n in names]) if names else np.zeros(0, np.int64)

    # ------------------------------------------------------------------ parameters
    def unpack(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """``{name: (P, *shape)}`` views of the candidate vectors ``w`` (P, n_params)."""
        if w.ndim != 2 or w.shape[1] != self.n_params:
            raise ValueError(f"weights of shape {w.shape}; expected (P, {self.n_params})")
        out, i = {}, 0
        for name, shape in self.layout:
            n = math.prod(shape)
            out[name] = w[:, i : i + n].reshape(w.shape[0], *shape)
            i += n
        for name, value in self.fixed.items():
            out[name] = np.broadcast_to(value, (w.shape[0], *value.shape))
        return out

    # ------------------------------------------------------------------ the flow
    def flow(self, p: dict[str, np.ndarray], x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``φ(x)`` (P, R, d) and ``J(x)`` (P, R, d, d) for every candidate's flow."""
        d = x.shape[-1]
        P, R = x.shape[:2]
        J = np.broadcast_to(np.eye(d), (P, R, d, d))
        x = x / self.length
        if self.axis_scale:
            raw = p[self.axis_key][:, None, :]  # (P, 1, d)
            scale = np.exp(self.axis_bound * np.tanh(raw / self.axis_bound))
            x = x * scale
            J = J * scale[..., None, :]  # J_c D: columns scaled
        z1, z2 = x[..., : self.split], x[..., self.split :]
        J1, J2 = J[..., : self.split, :], J[..., self.split :, :]
        for k in range(self.n_couplings):
            z1, z2, J1, J2 = self._coupling(p, k, z1, z2, J1, J2)
        return self.length * np.concatenate([z1, z2], -1), np.concatenate([J1, J2], -2)

    def _conditioner(
        self, p: dict[str, np.ndarray], k: int, c: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (P, 2, R', do) of the stacked (s, t) networks of coupling ``k`` at ``c``
        (P, R', dc), and their Jacobians (P, 2, R', do, dc)."""
        pre = f"{self.prefix}c{k}_"
        W1, b1, W2, b2, W3 = (p[pre + n] for n in ("W1", "b1", "W2", "b2", "W3"))
        a1, d1 = _selu(np.matmul(c[:, None], W1) + b1)  # (P, 2, R', h)
        a2, d2 = _selu(np.matmul(a1, W2) + b2)
        out = np.matmul(a2, W3)
        if pre + "b3" in p:
            out = out + p[pre + "b3"]
        tangents = [  # forward mode, one tangent per conditioner input
            np.matmul(d2 * np.matmul(d1 * W1[:, :, j : j + 1, :], W2), W3)
            for j in range(c.shape[-1])
        ]
        return out, np.stack(tangents, -1)

    def _coupling(
        self,
        p: dict[str, np.ndarray],
        k: int,
        z1: np.ndarray,
        z2: np.ndarray,
        J1: np.ndarray,
        J2: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One affine coupling: ``z2' = z2 exp(s(z1)) + t(z1)``, then the blocks swap roles."""
        R = z1.shape[1]
        if self.odd:
            out, M = self._conditioner(p, k, np.concatenate([z1, -z1], 1))
            plus, minus, Mp, Mm = out[:, :, :R], out[:, :, R:], M[:, :, :R], M[:, :, R:]
            raw, t = plus[:, 0] + minus[:, 0], plus[:, 1] - minus[:, 1]
            Ms, Mt = Mp[:, 0] - Mm[:, 0], Mp[:, 1] + Mm[:, 1]  # d/dz1 of the (−z1) half flips
        else:
            out, M = self._conditioner(p, k, z1)
            raw, t, Ms, Mt = out[:, 0], out[:, 1], M[:, 0], M[:, 1]
        th = np.tanh(raw / self.bound)
        es = np.exp(self.bound * th)  # exp(s), s = b tanh(raw / b)
        e2 = z2 * es
        C = Mt + (e2 * (1.0 - th * th))[..., None] * Ms  # ∂z2'/∂z1 (P, R, do, dc)
        J2n = es[..., None] * J2 + np.matmul(C, J1)
        return e2 + t, z1, J2n, J1

    # ------------------------------------------------------------------ the means
    def __call__(self, w: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Forces (P, R, 6) of candidates ``w`` (P, n_params) at observations ``obs`` (P, R, 12)."""
        w = np.ascontiguousarray(w, dtype=np.float64)
        p = self.unpack(w)
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        if self.kind == "mlp":
            return self._kernel(w, obs) if kernels_enabled() else self._mlp(p, obs)
        obs = reorder_axes(obs, self.perm)  # the law on the flow's axes (F6), forces back after
        u = self._kernel(w, obs) if kernels_enabled() else self._saturated(self._cnf(p, obs))
        return reorder_axes(u, self.inverse_perm)

    def _saturated(self, u: np.ndarray) -> np.ndarray:
        """``b tanh(u / b)`` per component with ``b = controller.saturation`` (or ``u``)."""
        if self.saturation is None:
            return u
        b = self.saturation
        return b * np.tanh(u / b)

    def _kernel(self, w: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The numba path (:func:`cnfctl.core.flow_kernels.population_cnf`, ``population_mlp``),
        on the full parameter vectors."""
        from cnfctl.core import flow_kernels as pk

        if self.index is not None:  # the fixed parameters around the searched ones
            full = np.repeat(self.base[None], w.shape[0], 0)
            full[:, self.index] = w
            w = full
        if self.kind == "mlp":
            return pk.population_mlp(w, obs, self.widths, pk.ACTIVATION_CODES[self.activation])
        spec = (
            self.n_couplings,
            self.odd,
            self.bound,
            self.length,
            self.axis_scale,
            self.axis_bound if self.axis_scale else 1.0,
        )
        sat = -1.0 if self.saturation is None else float(self.saturation)
        law = (
            self.kind == "cnf_ti",
            self.stiffness,
            self.damping,
            self.damping_kind == "flow",
            sat,
        )
        return pk.population_cnf((0,) * self.hidden, self.hidden, w, obs, spec, law)

    def _mlp(self, p: dict[str, np.ndarray], obs: np.ndarray) -> np.ndarray:
        h = obs
        for i in range(self.n_layers):
            W, b = p[f"layers.{i}.weight"], p[f"layers.{i}.bias"]  # (P, out, in), (P, out)
            h = np.matmul(h, W.swapaxes(1, 2)) + b[:, None, :]
            if i < self.n_layers - 1:
                h = _ACTIVATIONS[self.activation](h)
        return h

    def _cnf(self, p: dict[str, np.ndarray], obs: np.ndarray) -> np.ndarray:
        ps, vs, pp, vp = obs[..., 0:3], obs[..., 3:6], obs[..., 6:9], obs[..., 9:12]
        k, c = self.stiffness, self.damping
        flow_damping = self.damping_kind == "flow"
        if self.kind == "cnf_ti":
            phi, J = self.flow(p, ps - pp)
            f = k * _jt_v(J, phi)  # k J(e)ᵀ φ(e)
            if flow_damping:
                us = -_jt_v(J, c * _j_v(J, vs)) - f
                up = -_jt_v(J, c * _j_v(J, vp)) + f
            else:
                us, up = -c * vs - f, -c * vp + f
            return np.concatenate([us, up], -1)
        R = obs.shape[1]
        phi, J = self.flow(p, np.concatenate([ps, pp], 1))  # both agents, (P, 2R, ...)
        phis, phip, Js, Jp = phi[:, :R], phi[:, R:], J[:, :R], J[:, R:]
        ws, wp = k * (phis - phip), k * (phip - phis)  # k (L φ̄)_i, L of 2 agents
        if flow_damping:
            ws, wp = ws + c * _j_v(Js, vs), wp + c * _j_v(Jp, vp)
            return -np.concatenate([_jt_v(Js, ws), _jt_v(Jp, wp)], -1)
        return np.concatenate([-c * vs - _jt_v(Js, ws), -c * vp - _jt_v(Jp, wp)], -1)


def _jt_v(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Jᵀ v`` for stacks J (..., d, d), v (..., d)."""
    return np.matmul(v[..., None, :], J)[..., 0, :]


def _j_v(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J v`` for stacks J (..., d, d), v (..., d)."""
    return np.matmul(J, v[..., None])[..., 0]

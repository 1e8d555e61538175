"""A learned per-axis scale in front of a flow: ``φ(x) = φ_c(diag(e^a) x)`` (an odd ActNorm).

``AxisScaledFlow(flow)`` composes a diagonal linear map ``D = diag(exp(a))`` (one log-scale per
axis, no shift, so an odd ``flow`` stays odd: ``φ(−x) = −φ(x)``) with ``flow``:

    φ(x) = φ_c(D x),    J(x) = J_c(D x) D,    φ⁻¹(y) = D⁻¹ φ_c⁻¹(y)

a diffeomorphism whenever ``flow`` is one. The log-scales are bounded smoothly like the couplings'
(``a = b · tanh(raw / b)``, ``b = flow.scale_bound``, or 2 for an identity flow) and start at 0,
so at the start ``φ = φ_c``, unless a start value is given (``flow.axis_gains``). With
``flow.layers = 0`` the whole flow is the diagonal map, and the CNF-TI controller is linear
consensus with learned per-axis gains ``k e^{2 a_i}``.

Why: a per-axis rescaling is what the dual-arm task's detour needs first (a lower vertical than
horizontal gain; results/learning_check/EXPLORATION.md), and the RealNVP couplings at their
identity start can only reach it through second-order terms of their hidden layers (the even part
``s(z) + s(−z)`` of a network whose biases start at zero), while their first-order terms (shears
between axes) drift with the exploration noise. Not in the paper (Glow's ActNorm without shift).

Example:

>>> import torch
>>> from cnfctl.core.flows import Flow
>>> _ = torch.manual_seed(0)
>>> f = AxisScaledFlow(Flow(3, layers=2, hidden=8, odd=True, init="xavier"))
>>> with torch.no_grad():
...     _ = f.raw.copy_(torch.tensor([0.3, -0.2, 0.1]))
>>> x = torch.randn(4, 3)
>>> phi, jac = f(x)
>>> bool(torch.allclose(f.inverse(phi), x, atol=1e-5))
True
>>> bool(torch.allclose(f.phi(-x), -phi, atol=1e-5))  # odd (to float32 rounding)
True
>>> AxisScaledFlow(Flow(3, layers=0), log_scale=[0.5, 0.0, -0.5]).log_scale  # a given start
tensor([ 0.5000,  0.0000, -0.5000], grad_fn=<MulBackward0>)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = ["AxisScaledFlow", "LengthScaledFlow", "is_axis_scale"]


def is_axis_scale(name: str) -> bool:
    """Whether the parameter named ``name`` (a dotted path in a module) is the raw per-axis
    scale :attr:`AxisScaledFlow.raw` of a flow.

    >>> is_axis_scale("flow.raw"), is_axis_scale("raw"), is_axis_scale("flow.flow.c0_s_W3")
    (True, True, False)
    """
    return name.rsplit(".", 1)[-1] == AxisScaledFlow.SCALE


class AxisScaledFlow(nn.Module):
    """``φ_c ∘ diag(exp(a))``: ``flow`` behind a learned per-axis scale (see the module doc).

    Attributes ``d``, ``odd``, ``layers`` are the inner flow's (what the controllers check);
    ``raw`` (d) is the trainable parameter, ``log_scale`` the bounded ``a``.
    """

    #: The name of the trainable per-axis parameter (what the searches pick out by name).
    SCALE = "raw"

    def __init__(self, flow: nn.Module, log_scale: Sequence[float] | None = None) -> None:
        """``log_scale``: the start value of ``a`` (d numbers inside ``(−bound, bound)``);
        ``None``: zeros, ``φ = φ_c``."""
        super().__init__()
        self.flow = flow
        self.d, self.odd, self.layers = flow.d, flow.odd, flow.layers
        self.bound = float(getattr(flow, "scale_bound", 2.0))
        a = torch.zeros(flow.d) if log_scale is None else torch.tensor(log_scale, dtype=torch.float)
        if a.shape != (flow.d,) or not bool((a.abs() < self.bound).all()):
            raise ValueError(f"log_scale={log_scale!r}: need {flow.d} numbers in ±{self.bound}")
        self.raw = nn.Parameter(torch.atanh(a / self.bound) * self.bound)  # a = b tanh(raw / b)

    @property
    def log_scale(self) -> Tensor:
        """``a = bound · tanh(raw / bound)`` (d)."""
        return torch.tanh(self.raw * (1.0 / self.bound)) * self.bound

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(phi, jac)`` at ``x`` (..., d): ``φ_c(D x)`` and ``J_c(D x) D``."""
        scale = torch.exp(self.log_scale)
        if self.layers == 0:
            return x * scale, torch.diag_embed(scale.expand_as(x))
        phi, jac = self.flow(x * scale)
        return phi, jac * scale

    def phi(self, x: Tensor) -> Tensor:
        """``φ(x)`` only."""
        return self.flow.phi(x * torch.exp(self.log_scale))

    def inverse(self, y: Tensor) -> Tensor:
        """``φ⁻¹(y) = D⁻¹ φ_c⁻¹(y)``."""
        return self.flow.inverse(y) * torch.exp(-self.log_scale)


class LengthScaledFlow(nn.Module):
    """``φ(x) = ℓ φ_c(x / ℓ)``: a flow acting on coordinates in units of a fixed length ``ℓ``
    (``flow.length_scale`` [m]; docs/method.md, The flow φ, F5).

    The same family of diffeomorphisms (odd if φ_c is, identity if φ_c is), with ``J(x) =
    J_c(x / ℓ)``; what changes is how strongly the parameters act: the conditioner networks see
    errors of O(1) instead of O(ℓ / 1 m), so a perturbation of their weights (parameter-space
    search) or a gradient step changes the map at the task's scale.

    >>> import torch
    >>> from cnfctl.core.flows import Flow
    >>> f = LengthScaledFlow(Flow(3, layers=1, hidden=8, odd=True, init="xavier"), 0.05)
    >>> x = torch.randn(6, 3) * 0.1
    >>> phi, jac = f(x)
    >>> bool(torch.allclose(f.inverse(phi), x, atol=1e-6)), bool(torch.allclose(f.phi(-x), -phi))
    (True, True)
    """

    def __init__(self, flow: nn.Module, length: float) -> None:
        super().__init__()
        self.flow = flow
        self.length = float(length)
        self.d, self.odd, self.layers = flow.d, flow.odd, flow.layers

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        phi, jac = self.flow(x * (1.0 / self.length))
        return phi * self.length, jac

    def phi(self, x: Tensor) -> Tensor:
        return self.flow.phi(x * (1.0 / self.length)) * self.length

    def inverse(self, y: Tensor) -> Tensor:
        return self.flow.inverse(y * (1.0 / self.length)) * self.length

"""The per-axis scale in front of a flow (cnfctl/core/axis_scale.py): still a diffeomorphism, odd
when the inner flow is, exact Jacobian, identity at the start, trainable."""

from __future__ import annotations

import pytest
import torch

from cnfctl.core.axis_scale import AxisScaledFlow
from cnfctl.core.flows import Flow


def scaled(layers: int, odd: bool, seed: int = 0) -> AxisScaledFlow:
    torch.manual_seed(seed)
    f = AxisScaledFlow(Flow(3, layers=layers, hidden=8, odd=odd, init="xavier"))
    with torch.no_grad():
        f.raw.copy_(torch.tensor([0.4, -0.7, 0.2]))
    return f.double()


@pytest.mark.parametrize("layers", [0, 1, 2])
@pytest.mark.parametrize("odd", [False, True])
def test_bijective_with_the_exact_jacobian(layers, odd):
    f = scaled(layers, odd)
    x = torch.randn(7, 3, dtype=torch.float64)
    phi, jac = f(x)
    torch.testing.assert_close(f.inverse(phi), x)
    torch.testing.assert_close(f.phi(x), phi)
    for i in range(len(x)):
        ref = torch.autograd.functional.jacobian(f.phi, x[i])
        torch.testing.assert_close(jac[i], ref)
    if odd:
        torch.testing.assert_close(f.phi(-x), -phi)
        torch.testing.assert_close(f(-x)[1], jac)


def test_starts_as_the_inner_flow_and_is_trainable():
    torch.manual_seed(1)
    inner = Flow(3, layers=2, hidden=8, odd=True, init="xavier")
    f = AxisScaledFlow(inner)
    x = torch.randn(5, 3)
    torch.testing.assert_close(f(x)[0], inner(x)[0])
    phi, jac = f(x)
    (phi.square().sum() + jac.square().sum()).backward()
    assert f.raw.grad is not None and bool(f.raw.grad.abs().gt(0).all())


def test_log_scale_is_bounded():
    f = AxisScaledFlow(Flow(3, layers=0))
    with torch.no_grad():
        f.raw.fill_(1e6)
    assert bool(torch.isfinite(f(torch.ones(1, 3))[0]).all())
    assert float(f.log_scale.detach().max()) <= 2.0

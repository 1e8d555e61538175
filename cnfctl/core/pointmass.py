"""The point-mass closed loop of the demos (docs/method.md, "Point-mass demos"; paper Figs. 4-5).

Agents are point masses ``m_i ẍ_i = τ_i`` in R^d (``g = 0``) under a CNF controller. The
simulation is pure torch, batched over instances; ``cnfctl demo pointmass``
(:mod:`cnfctl.experiments.demos.pointmass_demo`) builds it from its config and adds the figure, the
trajectories file and the tracked run.

Integrators (fixed step ``dt``): ``rk4`` (default; along the demo trajectories ``V`` is
non-increasing up to rounding, < 1e-8 V(0) per step) and ``euler`` (semi-implicit: ``ẋ += dt ẍ``
then ``x += dt ẋ``; first order, its ``V`` may rise by O(dt²) per step).

>>> import torch
>>> from cnfctl.core.flows import Flow
>>> from cnfctl.core.graphs import adjacency
>>> sim = Simulation(Flow(2, layers=1, init="xavier"), "cnf_n", adjacency("complete", 3),
...                  stiffness=1.0, damping=1.0, damping_kind="constant", mass=torch.tensor(0.1))
>>> traj = sim.rollout(torch.zeros(1, 3, 2) + torch.arange(3.0)[:, None], torch.zeros(1, 3, 2),
...                    steps=10, dt=0.01)
>>> traj.x.shape, traj.V.shape
(torch.Size([1, 11, 3, 2]), torch.Size([1, 11]))
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from cnfctl.core import controllers, graphs
from cnfctl.core.flows import Flow

#: Controllers of the closed loop: CNF-N (any connected graph) or CNF-TI (n = 2, or a tree).
CONTROLLERS = ("cnf_n", "cnf_ti")
#: Fixed-step integrators: classical Runge-Kutta, or semi-implicit Euler.
INTEGRATORS = ("rk4", "euler")


@dataclass
class Trajectory:
    """Simulated trajectories: ``t`` (T+1,), ``x``, ``xdot`` (B, T+1, n, d), ``V`` (B, T+1)."""

    t: torch.Tensor
    x: torch.Tensor
    xdot: torch.Tensor
    V: torch.Tensor

    def consensus_error(self) -> torch.Tensor:
        """Max pairwise distance between agents, (B, T+1)."""
        diff = self.x[..., :, None, :] - self.x[..., None, :, :]
        return diff.norm(dim=-1).flatten(-2).amax(-1)


@dataclass
class Simulation:
    """Closed loop ``M ẍ = u(x, ẋ)`` of point masses under a CNF controller (docs/method.md,
    "Controllers").

    ``controller`` is ``cnf_n`` (Theorem 1, any connected graph) or ``cnf_ti`` (Theorem 2 for n = 2,
    the tree form for n > 2). ``mass`` is a scalar or per-agent tensor (n,).
    """

    flow: Flow
    controller: str
    A: torch.Tensor
    stiffness: float
    damping: float
    damping_kind: str
    mass: torch.Tensor
    normalize: bool = False

    def __post_init__(self) -> None:
        self.L = graphs.laplacian(self.A, normalize=self.normalize)
        self._m = self.mass.reshape(-1, 1) if self.mass.dim() else self.mass

    def control(self, x: torch.Tensor, xdot: torch.Tensor) -> torch.Tensor:
        """The control force u (…, n, d) of the configured controller."""
        if self.controller == "cnf_n":
            return controllers.cnf_n(
                self.flow, x, xdot, self.L, self.stiffness, self.damping, self.damping_kind
            )
        if x.shape[-2] == 2:
            return controllers.cnf_ti(
                self.flow, x, xdot, self.stiffness, self.damping, self.damping_kind
            )
        return controllers.cnf_ti_tree(
            self.flow, x, xdot, self.A, self.stiffness, self.damping, self.damping_kind
        )

    def lyapunov(self, x: torch.Tensor, xdot: torch.Tensor) -> torch.Tensor:
        """The controller's Lyapunov function V (…,): potential + ½ ẋᵀ M ẋ."""
        if self.controller == "cnf_n":
            return controllers.V_cnf_n(self.flow, x, xdot, self.L, self.stiffness, self.mass)
        if x.shape[-2] == 2:
            return controllers.V_cnf_ti(self.flow, x, xdot, self.stiffness, self.mass)
        return controllers.V_cnf_ti_tree(self.flow, x, xdot, self.A, self.stiffness, self.mass)

    def accel(self, x: torch.Tensor, xdot: torch.Tensor) -> torch.Tensor:
        return self.control(x, xdot) / self._m

    def step(
        self, x: torch.Tensor, xdot: torch.Tensor, dt: float, integrator: str = "rk4"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One fixed step of the integrator."""
        if integrator == "euler":
            xdot = xdot + dt * self.accel(x, xdot)
            return x + dt * xdot, xdot
        k1x, k1v = xdot, self.accel(x, xdot)
        k2x, k2v = xdot + 0.5 * dt * k1v, self.accel(x + 0.5 * dt * k1x, xdot + 0.5 * dt * k1v)
        k3x, k3v = xdot + 0.5 * dt * k2v, self.accel(x + 0.5 * dt * k2x, xdot + 0.5 * dt * k2v)
        k4x, k4v = xdot + dt * k3v, self.accel(x + dt * k3x, xdot + dt * k3v)
        x = x + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        xdot = xdot + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        return x, xdot

    @torch.no_grad()
    def rollout(
        self, x0: torch.Tensor, xdot0: torch.Tensor, steps: int, dt: float, integrator: str = "rk4"
    ) -> Trajectory:
        """Integrate from (x0, xdot0) of shape (B, n, d) for ``steps`` steps."""
        xs, vs = [x0], [xdot0]
        x, xdot = x0, xdot0
        for _ in range(steps):
            x, xdot = self.step(x, xdot, dt, integrator)
            xs.append(x)
            vs.append(xdot)
        X, Xd = torch.stack(xs, 1), torch.stack(vs, 1)
        V = self.lyapunov(X, Xd)
        return Trajectory(torch.arange(steps + 1, dtype=x0.dtype) * dt, X, Xd, V)


def random_states(
    instances: int, n: int, d: int, seed: int, pos_scale: float, vel_scale: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random initial positions and velocities (instances, n, d) in float64, uniform in
    ``[-pos_scale, pos_scale]`` and ``[-vel_scale, vel_scale]``, from ``seed`` alone."""
    gen = torch.Generator().manual_seed(seed)
    shape = (instances, n, d)
    x0 = (2 * torch.rand(shape, generator=gen, dtype=torch.float64) - 1) * pos_scale
    v0 = (2 * torch.rand(shape, generator=gen, dtype=torch.float64) - 1) * vel_scale
    return x0, v0

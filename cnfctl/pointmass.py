"""Point-mass consensus experiments (SPEC §4, paper Figs. 4-5).

Agents are point masses ``m_i ẍ_i = τ_i`` in R^d (``g = 0``) under a CNF controller with a random
flow. The simulation is pure torch (batched over instances); :func:`run_demo` adds the edges: a
figure, ``trajectories.npz``, the resolved config and an MLflow run.

Integrators (fixed step ``dt``): ``rk4`` (default; along the demo trajectories ``V`` is
non-increasing up to rounding, < 1e-8 V(0) per step) and ``euler`` (semi-implicit: ``ẋ += dt ẍ``
then ``x += dt ẋ``; first order, its ``V`` may rise by O(dt²) per step).

>>> import torch
>>> from cnfctl.flows import Flow
from cnfctl.outputs import atomic_folder
>>> from cnfctl.graphs import adjacency
>>> sim = Simulation(Flow(2, layers=1, init="xavier"), "cnf_n", adjacency("complete", 3),
...                  stiffness=1.0, damping=1.0, damping_kind="constant", mass=torch.tensor(0.1))
>>> traj = sim.rollout(torch.zeros(1, 3, 2) + torch.arange(3.0)[:, None], torch.zeros(1, 3, 2),
...                    steps=10, dt=0.01)
>>> traj.x.shape, traj.V.shape
(torch.Size([1, 11, 3, 2]), torch.Size([1, 11]))
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from cnfctl import controllers, graphs
from cnfctl.config import ConfigError, require
from cnfctl.flows import Flow
from cnfctl.outputs import atomic_folder

CONTROLLERS = ("cnf_n", "cnf_ti")
GRAPHS = ("complete", "path", "ring", "star", "custom")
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
    """Closed loop ``M ẍ = u(x, ẋ)`` of point masses under a CNF controller (SPEC §3, §4).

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


@dataclass
class DemoResult:
    out: Path
    figure: Path
    trajectories: Path
    final_error: float
    run_id: str | None


def validate(cfg: DictConfig) -> None:
    """Check the demo config; raise a one-line :class:`ConfigError` naming the bad value."""
    require(isinstance(cfg.n, int) and cfg.n >= 2, f"n={cfg.n} is not allowed: need n >= 2 agents")
    require(isinstance(cfg.d, int) and cfg.d >= 1, f"d={cfg.d} is not allowed: need d >= 1")
    require(
        cfg.controller in CONTROLLERS,
        f"controller '{cfg.controller}' is unknown (choose from: {', '.join(CONTROLLERS)})",
    )
    require(
        cfg.graph in GRAPHS, f"graph '{cfg.graph}' is unknown (choose from: {', '.join(GRAPHS)})"
    )
    require(
        cfg.integrator in INTEGRATORS,
        f"integrator '{cfg.integrator}' is unknown (choose from: {', '.join(INTEGRATORS)})",
    )
    for key in ("steps", "instances"):
        require(
            isinstance(cfg[key], int) and cfg[key] >= 1,
            f"{key}={cfg[key]} is not allowed: need a positive integer",
        )
    require(
        isinstance(cfg.layers, int) and cfg.layers >= 0,
        f"layers={cfg.layers} is not allowed: need an integer >= 0 (0 = identity flow)",
    )
    for key in ("dt", "mass", "hidden", "flow_gain"):
        require(cfg[key] > 0, f"{key}={cfg[key]} is not allowed: need a positive value")
    require(cfg.damping > 0, f"damping={cfg.damping} is not allowed: need damping > 0")
    require(cfg.stiffness > 0, f"stiffness={cfg.stiffness} is not allowed: need stiffness > 0")
    if cfg.translate:
        require(
            len(cfg.translation) == cfg.d,
            f"translation={list(cfg.translation)} must have d={cfg.d} entries",
        )


def build(cfg: DictConfig) -> Simulation:
    """The simulation a demo config describes (graph checked, flow seeded by ``cfg.seed``)."""
    validate(cfg)
    if cfg.graph == "custom":
        require(
            cfg.adjacency is not None, "graph=custom needs adjacency=[[0,1],[1,0]] (an n x n list)"
        )
        A = graphs.adjacency(OmegaConf.to_container(cfg.adjacency), cfg.n, dtype=torch.float64)
    else:
        A = graphs.adjacency(cfg.graph, cfg.n, dtype=torch.float64)
    graphs.check_connected(A)
    if cfg.controller == "cnf_ti" and cfg.n > 2 and not graphs.is_tree(A):
        raise ConfigError(
            f"controller cnf_ti on the {cfg.graph} graph with n={cfg.n} is not allowed: CNF-TI for "
            "n > 2 needs a tree (graph=path or graph=star), or use controller=cnf_n"
        )
    torch.manual_seed(cfg.seed)
    flow = Flow(
        cfg.d, layers=cfg.layers, hidden=cfg.hidden, odd=cfg.controller == "cnf_ti", init=cfg.init
    ).to(torch.float64)
    if cfg.init == "xavier":
        with torch.no_grad():  # soften the random flow: scale the last layers of s and t
            for name, p in flow.named_parameters():
                if name.endswith("W3"):
                    p.mul_(cfg.flow_gain)
    return Simulation(
        flow,
        cfg.controller,
        A,
        float(cfg.stiffness),
        float(cfg.damping),
        cfg.damping_kind,
        torch.tensor(float(cfg.mass), dtype=torch.float64),
        normalize=bool(cfg.normalize),
    )


def initial_states(cfg: DictConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Random initial positions and velocities (instances, n, d), from ``cfg.seed`` alone."""
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    shape = (cfg.instances, cfg.n, cfg.d)
    x0 = (2 * torch.rand(shape, generator=gen, dtype=torch.float64) - 1) * cfg.init_pos_scale
    v0 = (2 * torch.rand(shape, generator=gen, dtype=torch.float64) - 1) * cfg.init_vel_scale
    return x0, v0


def simulate(cfg: DictConfig) -> dict[str, Trajectory]:
    """Run the demo's instances (and, with ``translate``, the translated copies).

    Runs on one thread: the tensors are tiny, and intra-op threads only add synchronisation.
    """
    torch.set_num_threads(1)
    sim = build(cfg)
    x0, v0 = initial_states(cfg)
    out = {"base": sim.rollout(x0, v0, cfg.steps, cfg.dt, cfg.integrator)}
    if cfg.translate:
        shift = torch.tensor(list(cfg.translation), dtype=torch.float64)
        out["translated"] = sim.rollout(x0 + shift, v0, cfg.steps, cfg.dt, cfg.integrator)
    return out


def plot(trajs: dict[str, Trajectory], cfg: DictConfig, path: Path) -> None:
    """Trajectories (colour = instance, line style = agent) plus V(t) and the consensus error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = trajs["base"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1.3, 1, 1]})
    ax = axes[0]
    colours = plt.cm.tab10.colors
    styles = ["-", "--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1))]
    for name, traj in trajs.items():
        alpha = 1.0 if name == "base" else 0.6
        for b in range(traj.x.shape[0]):
            for i in range(traj.x.shape[2]):
                xy = traj.x[b, :, i, :].numpy()
                y = xy[:, 1] if xy.shape[1] > 1 else traj.t.numpy()
                ax.plot(
                    xy[:, 0],
                    y,
                    color=colours[b % 10],
                    ls=styles[i % len(styles)],
                    lw=1.4,
                    alpha=alpha,
                )
                ax.plot(xy[0, 0], y[0], "o", color=colours[b % 10], ms=4, alpha=alpha)
                ax.plot(xy[-1, 0], y[-1], "*", color=colours[b % 10], ms=8, alpha=alpha)
    title = f"{cfg.controller.upper().replace('_', '-')}, n={cfg.n}, {cfg.graph} graph, "
    title += f"{cfg.layers}-layer flow"
    if "translated" in trajs:
        title += " (faded: translated start)"
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$" if cfg.d > 1 else "t")
    ax.set_aspect("equal" if cfg.d > 1 else "auto", adjustable="datalim")
    t = base.t.numpy()
    for b in range(base.x.shape[0]):
        axes[1].semilogy(t, base.V[b].clamp_min(1e-30).numpy(), color=colours[b % 10])
        err = base.consensus_error()[b].clamp_min(1e-16).numpy()
        axes[2].semilogy(t, err, color=colours[b % 10])
    axes[1].set_title("Lyapunov function V(t)", fontsize=10)
    axes[1].set_xlabel("t [s]")
    axes[2].set_title("consensus error max$_{ij}$ |x$_i$ − x$_j$|", fontsize=10)
    axes[2].set_xlabel("t [s]")
    for a in axes[1:]:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _default_out(cfg: DictConfig) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs/demo") / f"pointmass-{cfg.controller}-n{cfg.n}-{stamp}-{os.getpid()}"


def run_demo(cfg: DictConfig) -> DemoResult:
    """Simulate, then write figure, trajectories and config into ``cfg.out`` and log to MLflow.

    Nothing is written unless the config is valid; files are written into a temporary folder that
    is renamed to ``out`` at the end, so an interrupted demo leaves no half-written folder.
    """
    from cnfctl import tracking

    trajs = simulate(cfg)
    uri = tracking.configure(cfg.tracking.uri, cfg.tracking.artifact_root)
    out = Path(cfg.out) if cfg.out else _default_out(cfg)
    with atomic_folder(out) as tmp:
        plot(trajs, cfg, tmp / "pointmass.png")
        arrays: dict[str, Any] = {}
        for name, traj in trajs.items():
            suffix = "" if name == "base" else f"_{name}"
            arrays.update(
                {
                    f"x{suffix}": traj.x.numpy(),
                    f"xdot{suffix}": traj.xdot.numpy(),
                    f"V{suffix}": traj.V.numpy(),
                }
            )
        import numpy as np

        np.savez(tmp / "trajectories.npz", t=trajs["base"].t.numpy(), **arrays)
        OmegaConf.save(cfg, tmp / "config.yaml")
    err = trajs["base"].consensus_error()
    final_error = float(err[:, -1].max())
    run_id = _log(cfg, out, err, trajs, uri)
    return DemoResult(out, out / "pointmass.png", out / "trajectories.npz", final_error, run_id)


def _log(
    cfg: DictConfig, out: Path, err: torch.Tensor, trajs: dict[str, Trajectory], uri: str
) -> str:
    import mlflow

    from cnfctl import tracking
    from cnfctl.config import to_flat_dict

    exp = tracking.experiment_id(cfg.experiment)
    with mlflow.start_run(experiment_id=exp, run_name=out.name) as run:
        tracking.log_params_flat(
            {k: v for k, v in to_flat_dict(cfg).items() if not k.startswith("tracking.")}
        )
        V = trajs["base"].V
        mlflow.log_metrics(
            {
                "initial_consensus_error": float(err[:, 0].max()),
                "final_consensus_error": float(err[:, -1].max()),
                "final_relative_consensus_error": float((err[:, -1] / err[:, 0]).max()),
                "max_V_increase": float((V[:, 1:] - V[:, :-1]).max()),
            }
        )
        mlflow.log_artifacts(str(out))
        return run.info.run_id

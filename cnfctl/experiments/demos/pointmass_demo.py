"""`cnfctl demo pointmass`: point-mass consensus under a CNF controller (paper Figs. 4-5).

:func:`run_demo` takes the composed ``conf/pointmass.yaml``, builds the closed loop of
:class:`cnfctl.core.pointmass.Simulation` (graph checked, a random flow seeded by ``seed``),
simulates ``instances`` random initial states (and, with ``translate``, the same states
translated), and writes into ``out`` (default ``runs/demo/pointmass-…/``): ``pointmass.png``
(trajectories, V(t), consensus error), ``trajectories.npz`` and the resolved ``config.yaml``,
logged as a tracked run (experiment ``demo-pointmass``). docs/method.md, "Point-mass demos".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from cnfctl import runs, tracking
from cnfctl.config import load_defaults, to_flat_dict
from cnfctl.core import graphs
from cnfctl.core.flows import Flow
from cnfctl.core.pointmass import CONTROLLERS, INTEGRATORS, Simulation, Trajectory, random_states
from cnfctl.errors import ConfigError, require, require_choice
from cnfctl.experiments.drawing.figures import save
from cnfctl.outputs import atomic_folder, check_output, default_out
from cnfctl.schema import as_dict, command_config
from cnfctl.schema.commands import PointmassConfig

GRAPHS = (*graphs.GRAPHS, "custom")


@dataclass
class DemoResult:
    """What :func:`run_demo` wrote and measured."""

    out: Path
    figure: Path
    trajectories: Path
    final_error: float
    run_id: str | None


def validate(cfg: PointmassConfig | DictConfig) -> PointmassConfig:
    """The typed demo config (its schema checks each value and the trajectory's size:
    :class:`~cnfctl.schema.commands.PointmassConfig`) with the choices the math core defines
    (controller, graph, integrator); a one-line :class:`ConfigError` naming the bad value."""
    if not isinstance(cfg, PointmassConfig):
        cfg = command_config(cfg)
    else:
        cfg.check()
    require_choice("controller", cfg.controller, CONTROLLERS)
    require_choice("graph", cfg.graph, GRAPHS)
    require_choice("integrator", cfg.integrator, INTEGRATORS)
    return cfg


def build(cfg: PointmassConfig | DictConfig) -> Simulation:
    """The simulation a demo config describes (graph checked, flow seeded by ``cfg.seed``)."""
    cfg = validate(cfg)
    if cfg.graph == "custom":
        require(
            cfg.adjacency is not None, "graph=custom needs adjacency=[[0,1],[1,0]] (an n x n list)"
        )
        A = graphs.adjacency(cfg.adjacency, cfg.n, dtype=torch.float64)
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


def initial_states(cfg: PointmassConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Random initial positions and velocities (instances, n, d), from ``cfg.seed`` alone."""
    return random_states(
        cfg.instances, cfg.n, cfg.d, cfg.seed + 1, cfg.init_pos_scale, cfg.init_vel_scale
    )


def simulate(cfg: PointmassConfig | DictConfig) -> dict[str, Trajectory]:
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


#: V above this multiple of its start means the integration is unstable (V cannot grow).
V_GROWTH_LIMIT = 1e3


def check_stable(trajs: dict[str, Trajectory], cfg: DictConfig) -> None:
    """Refuse a diverged simulation (a non-finite state, or V grown :data:`V_GROWTH_LIMIT`-fold,
    which the closed loop cannot do): a one-line :class:`ConfigError` naming the step and dt."""
    for traj in trajs.values():
        x_ok = torch.isfinite(traj.x).flatten(2).all(-1)  # (B, T+1)
        finite = x_ok & torch.isfinite(traj.xdot).flatten(2).all(-1)
        finite &= torch.isfinite(traj.V)
        grown = V_GROWTH_LIMIT * traj.V[:, :1].clamp_min(1e-300) < traj.V
        bad = (~finite | grown).any(0).nonzero()
        if len(bad):
            k = int(bad[0])
            what = (
                "a non-finite state"
                if not bool(finite[:, k].all())
                else f"V grown {V_GROWTH_LIMIT:g}-fold"
            )
            raise ConfigError(
                f"the simulation diverged ({what} at step {k}, t={float(traj.t[k]):.3g} s): "
                f"dt={cfg.dt} is too large a step for {cfg.integrator} on this system; use a "
                f"smaller --dt (default {load_defaults('pointmass')['dt']})"
            )


#: Relative precision floor of V(t) and of the consensus error in the figure: below this
#: fraction of its start value a curve is rounding noise (float64), and is not drawn.
PRECISION_FLOOR = 1e-12


def above_floor(values: np.ndarray, floor: float = PRECISION_FLOOR) -> np.ndarray:
    """``values`` (a decaying curve) up to where it first falls below ``floor`` times its start
    value; NaN from there on (matplotlib leaves NaN out).

    >>> above_floor(np.array([1.0, 1e-6, 1e-13, 1e-9]))
    array([1.e+00, 1.e-06,    nan,    nan])
    """
    v = np.asarray(values, dtype=float).copy()
    low = np.flatnonzero(v < floor * abs(v[0])) if v.size else []
    if len(low):
        v[low[0] :] = np.nan
    return v


def floor_time(t: np.ndarray, V: np.ndarray, floor: float = PRECISION_FLOOR) -> float:
    """The time by which every instance's V (rows of ``V``) has first fallen below ``floor``
    times its start, plus a 15 % margin (at most ``t[-1]``); ``t[-1]`` if one never does: the
    end of the figure's time axis.

    >>> floor_time(np.arange(5.0), np.array([[1.0, 1e-3, 1e-13, 0, 0], [1.0, 1e-13, 0, 0, 0]]))
    2.3
    """
    first = []
    for v in np.asarray(V, dtype=float):
        low = np.flatnonzero(v < floor * abs(v[0]))
        if not low.size:
            return float(t[-1])
        first.append(t[low[0]])
    end = max(first)
    return float(min(t[-1], t[0] + 1.15 * (end - t[0])))


def _trajectory_key(ax: Any, n_agents: int, styles: list, translated: bool) -> None:
    """The trajectory panel's key, below it: one line style per agent, the start and end
    markers, and what the colours are."""
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color="0.3", ls=styles[i % len(styles)], label=f"agent {i + 1}")
        for i in range(n_agents)
    ]
    handles += [
        Line2D([], [], color="0.3", marker="o", ls="", ms=4, label="start"),
        Line2D([], [], color="0.3", marker="*", ls="", ms=8, label="end"),
    ]
    colours = "colour: initial state (instance)"
    title = colours + (", faded: translated start" if translated else "")
    ax.legend(
        handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=min(4, len(handles)),
        fontsize=8, frameon=False, title=title, title_fontsize=8,
    )  # fmt: skip


def plot(trajs: dict[str, Trajectory], cfg: DictConfig, path: Path, spec: bool = False) -> Any:
    """Trajectories (colour = instance, line style = agent) plus V(t) and the consensus error
    against time up to where V reaches its floor (:func:`floor_time`); saves ``path`` (with
    ``spec``, its :func:`cnfctl.experiments.drawing.figures.figure_spec` beside it) and returns
    the (closed) matplotlib figure."""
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
    ax.set_xlabel("$x_1$ [m]")
    ax.set_ylabel("$x_2$ [m]" if cfg.d > 1 else "t [s]")
    ax.set_aspect("equal" if cfg.d > 1 else "auto", adjustable="datalim")
    _trajectory_key(ax, traj.x.shape[2], styles, "translated" in trajs)
    t = base.t.numpy()
    err = base.consensus_error()
    for b in range(base.x.shape[0]):
        axes[1].semilogy(t, above_floor(base.V[b].numpy()), color=colours[b % 10])
        axes[2].semilogy(t, above_floor(err[b].numpy()), color=colours[b % 10])
    axes[1].set_title("Lyapunov function V(t)", fontsize=10)
    axes[1].set_xlabel("t [s]")
    axes[2].set_title("consensus error max$_{ij}$ |x$_i$ − x$_j$|", fontsize=10)
    axes[2].set_xlabel("t [s]")
    for a in axes[1:]:
        a.grid(alpha=0.3)
        a.set_xlim(t[0], floor_time(t, base.V.numpy()))
        a.text(
            0.98, 0.98, f"drawn down to {PRECISION_FLOOR:.0e} of its start (rounding below)",
            transform=a.transAxes, ha="right", va="top", fontsize=7, color="0.4",
        )  # fmt: skip
    fig.tight_layout()
    save(fig, path, spec=spec)
    return fig


def run_demo(cfg: PointmassConfig | DictConfig) -> DemoResult:
    """Simulate, then write figure, trajectories and config into ``cfg.out`` and log to MLflow.

    Nothing is written unless the config is valid (typed here, :func:`validate`); files are
    written into a temporary folder that is renamed to ``out`` at the end, so an interrupted demo
    leaves no half-written folder.
    """
    cfg = validate(cfg)
    name = f"pointmass-{cfg.controller}-n{cfg.n}-"
    out = Path(cfg.out) if cfg.out else default_out(Path("runs/demo"), name)
    check_output(out, "--out")  # before the simulation, the store or any run
    trajs = simulate(cfg)
    check_stable(trajs, cfg)  # a diverged simulation: an error, before any output or run
    tracking.configure(cfg.tracking.uri, cfg.tracking.artifact_root)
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
        np.savez(tmp / "trajectories.npz", t=trajs["base"].t.numpy(), **arrays)
        OmegaConf.save(OmegaConf.create(as_dict(cfg)), tmp / runs.CONFIG)
    err = trajs["base"].consensus_error()
    final_error = float(err[:, -1].max())
    run_id = _log(cfg, out, err, trajs)
    return DemoResult(out, out / "pointmass.png", out / "trajectories.npz", final_error, run_id)


def _log(cfg: DictConfig, out: Path, err: torch.Tensor, trajs: dict[str, Trajectory]) -> str:
    """The demo as a tracked run: the config as params, closed-loop metrics, the files."""
    params = {k: v for k, v in to_flat_dict(as_dict(cfg)).items() if not k.startswith("tracking.")}
    tags = tracking.provenance_tags(runs.command_line(), "cnfctl demo pointmass")
    V = trajs["base"].V
    metrics = {
        "initial_consensus_error": float(err[:, 0].max()),
        "final_consensus_error": float(err[:, -1].max()),
        "final_relative_consensus_error": float((err[:, -1] / err[:, 0]).max()),
        "max_V_increase": float((V[:, 1:] - V[:, :-1]).max()),
    }
    with tracking.started_run(cfg.experiment, out.name, tags, params) as run_id:
        tracking.log_metrics(run_id, metrics)
        tracking.log_artifact(run_id, out)
    return run_id

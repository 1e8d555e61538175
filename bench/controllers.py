"""Speed of the CNF mean actions (flow φ, Jacobian, control law), measured side by side in one run.

    .venv/bin/python bench/controllers.py [--quick]

Setting of the learned policies (docs/learning.md): n = 2 agents, d = 3, flows of 2 layers of
width 16 (Xavier init, odd for CNF-TI), observation (B, 12) -> mean force (B, 6). Compared against

(a) an MLP [16, 16] (Tanh, SB3's default activation) on the same 12-dim input with output 6, and
(b) the same controller with a naive Jacobian: one reverse-mode backward pass per row of φ.

Paths: batch 1 under ``torch.no_grad`` (rollout) and batches 250 and 5000 forward + backward of
``sum(u²)`` to the parameters (PPO update). One thread. Candidates are timed in interleaved blocks
(round-robin, alternating order, so machine noise hits all alike) on this thread's CPU clock (time
spent descheduled by other processes is not counted); each figure is the median over blocks.
For reference the table also lists φ alone (values, no Jacobian) of the two flows: the floor of
any mean action that evaluates the flow.

Targets (PASS/MISS printed per line):
  - batch-1 rollout: CNF-TI and CNF-N within 10x the MLP, and >= 10x faster than (b);
  - batch-5000 fwd+bwd: CNF-TI and CNF-N within 15x the MLP.
The analytic Jacobian is checked against (b) before timing (assert).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import timeit
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cnfctl.config import load_defaults  # noqa: E402
from cnfctl.core import controllers, graphs  # noqa: E402
from cnfctl.core.flows import Flow  # noqa: E402

N_AGENTS, D = 2, 3  # the two object points of the dual-arm task, in R^3
_FLOW, _GAINS = load_defaults("flow/default"), load_defaults("controller/default")
LAYERS, HIDDEN = int(_FLOW["layers"]), int(_FLOW["hidden"])  # 2 x 16
STIFFNESS, DAMPING = float(_GAINS["stiffness"]), float(_GAINS["damping"])
ROLLOUT_MLP_X, ROLLOUT_NAIVE_X, UPDATE_MLP_X = 10.0, 10.0, 15.0


class NaiveJacobianFlow(nn.Module):
    """Wraps a :class:`Flow`: same φ, Jacobian by one backward pass per output row (baseline b)."""

    def __init__(self, flow: Flow) -> None:
        super().__init__()
        self.flow = flow
        self.d, self.odd, self.layers = flow.d, flow.odd, flow.layers

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        train = torch.is_grad_enabled()
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            phi = self.flow.phi(xg)
            rows = [
                torch.autograd.grad(phi[..., i].sum(), xg, create_graph=train, retain_graph=True)[0]
                for i in range(self.d)
            ]
        jac = torch.stack(rows, -2)
        return (phi if train else phi.detach()), (jac if train else jac.detach())


def split(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """obs (..., 12) = [p_s, v_s, p_p, v_p] -> x, xdot (..., 2, 3)."""
    o = obs.reshape(*obs.shape[:-1], 4, 3)
    return o[..., 0::2, :], o[..., 1::2, :]


def cnf_ti_mean(flow: nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    def mean(obs: torch.Tensor) -> torch.Tensor:
        x, xdot = split(obs)
        return controllers.cnf_ti(flow, x, xdot, STIFFNESS, DAMPING).reshape(*obs.shape[:-1], 6)

    return mean


def cnf_n_mean(flow: nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    L = graphs.laplacian(graphs.adjacency("complete", N_AGENTS))

    def mean(obs: torch.Tensor) -> torch.Tensor:
        x, xdot = split(obs)
        return controllers.cnf_n(flow, x, xdot, L, STIFFNESS, DAMPING).reshape(*obs.shape[:-1], 6)

    return mean


def interleaved(cands: dict[str, Callable[[], object]], number: int, rounds: int) -> dict:
    """Median CPU seconds per call of each candidate: ``timeit`` blocks of ``number`` calls on this
    thread's CPU clock, round-robin over the candidates (order reversed every other round)."""
    timers = {k: timeit.Timer(f, timer=time.thread_time) for k, f in cands.items()}
    times: dict[str, list[float]] = {k: [] for k in cands}
    for t in timers.values():  # warm-up
        t.timeit(1)
    for r in range(rounds):
        for k in list(timers) if r % 2 == 0 else list(reversed(timers)):
            times[k].append(timers[k].timeit(number) / number)
    return {k: statistics.median(v) for k, v in times.items()}


def fwd_bwd(
    mean: Callable[[torch.Tensor], torch.Tensor], params: list[torch.Tensor], obs: torch.Tensor
) -> Callable[[], None]:
    def step() -> None:
        for p in params:
            p.grad = None
        mean(obs).square().sum().backward()

    return step


def check_jacobians(flow: Flow, naive: NaiveJacobianFlow) -> None:
    for b in (1, 250, 5000):
        x = torch.randn(b, D)
        phi, jac = flow(x)
        phi_b, jac_b = naive(x)
        assert torch.allclose(phi, phi_b, atol=1e-5), "phi differs from the naive flow"
        assert torch.allclose(jac, jac_b, atol=1e-4, rtol=1e-4), "analytic Jacobian != naive"


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rounds = 7 if args.quick else 21

    flow_ti = Flow(D, LAYERS, HIDDEN, odd=True, init="xavier")
    flow_n = Flow(D, LAYERS, HIDDEN, odd=False, init="xavier")
    naive_ti, naive_n = NaiveJacobianFlow(flow_ti), NaiveJacobianFlow(flow_n)
    check_jacobians(flow_ti, naive_ti)
    check_jacobians(flow_n, naive_n)
    mlp = nn.Sequential(
        nn.Linear(12, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, 6)
    )
    means = {
        "MLP [16,16]": (mlp, list(mlp.parameters())),
        "CNF-TI": (cnf_ti_mean(flow_ti), list(flow_ti.parameters())),
        "CNF-N": (cnf_n_mean(flow_n), list(flow_n.parameters())),
        "CNF-TI naive J": (cnf_ti_mean(naive_ti), list(flow_ti.parameters())),
        "CNF-N naive J": (cnf_n_mean(naive_n), list(flow_n.parameters())),
    }
    obs1 = torch.randn(1, 12)
    with torch.no_grad():
        for name in ("CNF-TI", "CNF-N"):  # the naive and analytic controllers agree
            u, u_b = means[name][0](obs1), means[name + " naive J"][0](obs1)
            assert torch.allclose(u, u_b, atol=1e-3, rtol=1e-4), name
        x1, _ = split(obs1)
        e1 = x1[:, 0] - x1[:, 1]
        floors = {
            "phi only (odd)": lambda: flow_ti.phi(e1),
            "phi only (plain)": lambda: flow_n.phi(x1),
        }
        rollout = interleaved(
            {**{k: (lambda f=f: f(obs1)) for k, (f, _) in means.items()}, **floors},
            number=200,
            rounds=rounds,
        )
    update = {}
    for b in (250, 5000):
        obs = torch.randn(b, 12)
        cands = {k: fwd_bwd(f, p, obs) for k, (f, p) in means.items()}
        update[b] = interleaved(cands, number=max(1, 2000 // b), rounds=max(5, rounds // 2))

    print(
        f"cnfctl controller bench: n={N_AGENTS}, d={D}, flow {LAYERS} layers x {HIDDEN}, "
        f"torch {torch.__version__}, 1 thread, load average {os.getloadavg()[0]:.1f}"
    )
    header = (
        f"{'mean action':<16} {'batch 1 no_grad':>16} {'b=250 fwd+bwd':>15} {'b=5000 fwd+bwd':>16}"
    )
    print(header)
    print("-" * len(header))
    for k in means:
        print(
            f"{k:<16} {rollout[k] * 1e6:>13.1f} us {update[250][k] * 1e3:>12.2f} ms "
            f"{update[5000][k] * 1e3:>13.2f} ms"
        )
    for k in floors:
        print(
            f"{k:<16} {rollout[k] * 1e6:>13.1f} us   ({rollout[k] / rollout['MLP [16,16]']:.1f}x "
            "the MLP: flow values at batch 1, no Jacobian, no control law)"
        )
    print()
    mlp_key = "MLP [16,16]"
    results = []
    for name in ("CNF-TI", "CNF-N"):
        r_mlp = rollout[name] / rollout[mlp_key]
        r_naive = rollout[name + " naive J"] / rollout[name]
        u250 = update[250][name] / update[250][mlp_key]
        u5000 = update[5000][name] / update[5000][mlp_key]
        n250 = update[250][name + " naive J"] / update[250][name]
        n5000 = update[5000][name + " naive J"] / update[5000][name]
        results += [r_mlp <= ROLLOUT_MLP_X, r_naive >= ROLLOUT_NAIVE_X, u5000 <= UPDATE_MLP_X]
        print(
            f"{name}: batch-1 rollout {r_mlp:5.2f}x the MLP (target <= {ROLLOUT_MLP_X:g}x) "
            f"{verdict(r_mlp <= ROLLOUT_MLP_X)}"
        )
        print(
            f"{name}: batch-1 rollout {r_naive:5.2f}x faster than naive J "
            f"(target >= {ROLLOUT_NAIVE_X:g}x) {verdict(r_naive >= ROLLOUT_NAIVE_X)}"
        )
        print(
            f"{name}: batch-5000 fwd+bwd {u5000:5.2f}x the MLP (target <= {UPDATE_MLP_X:g}x) "
            f"{verdict(u5000 <= UPDATE_MLP_X)}"
        )
        print(
            f"{name}: batch-250 fwd+bwd {u250:5.2f}x the MLP; vs naive J: "
            f"{n250:4.2f}x (b=250), {n5000:4.2f}x (b=5000) faster  (no target)"
        )
    print()
    print(f"targets passed: {sum(results)}/{len(results)}")


if __name__ == "__main__":
    main()

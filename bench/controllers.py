"""Speed of the CNF mean actions (flow φ, Jacobian, control law), measured side by side in one run.

    .venv/bin/python bench/controllers.py [--quick]

Setting of the learned policies: n = 2 agents, d = 3, flows of 2 layers of width 16 (Xavier init,
odd for CNF-TI), observation (B, 12) -> mean force (B, 6) through
:class:`cnfctl.learners.policies.means.CNFMean` as the policies call it (torch tensors in and out).
Compared against an MLP [16, 16] (Tanh, SB3's default activation) on the same 12-dim input with
output 6. The CNF means run on the numba fast path (``fast``) and, for reference, on the eager torch
reference (``reference``, ``cnfctl.core.flows.set_kernels``).

Paths: batch 1 under ``torch.no_grad`` (rollout), batches 128 (a PPO minibatch) and 5000 forward +
backward of ``sum(u²)`` to the parameters (PPO update), and the population mean of parameter-space
search (:class:`cnfctl.learners.search.population.PopulationMean`, P = 32 candidates, one
observation each). One thread. Candidates are timed in interleaved blocks (round-robin, alternating
order, so machine noise hits all alike) on this thread's CPU clock (time spent descheduled by other
processes is not counted); each figure is the median over blocks. The kernels are compiled (or
loaded from numba's cache) before timing, and the fast path is checked against the reference
(assert).

Targets (PASS/MISS printed per line):
  - CNF-TI mean action at batch 1 (no grad): <= 3x the MLP;
  - CNF-TI forward + backward at batch 5000: <= 8x the MLP.
Batch 128, the fast path against the reference and the population call are reported without a
target. The figures are recorded into results/bench/figures.json (bench/figures.py; ``--figures``
for another file), from which scripts/bench_table.py writes the README's bench table.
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

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from figures import Figure, figure, record  # noqa: E402 - bench/ is not a package

from cnfctl.config import load_defaults  # noqa: E402
from cnfctl.core.flows import kernels  # noqa: E402
from cnfctl.learners.policies.means import build_cnf_mean  # noqa: E402
from cnfctl.learners.search.population import PopulationMean  # noqa: E402

_FLOW, _GAINS = load_defaults("flow/default"), load_defaults("controller/default")
LAYERS, HIDDEN = int(_FLOW["layers"]), int(_FLOW["hidden"])  # 2 x 16
STIFFNESS, DAMPING = float(_GAINS["stiffness"]), float(_GAINS["damping"])
ROLLOUT_MLP_X, UPDATE_MLP_X = 3.0, 8.0
MLP_KEY = "MLP [16,16]"
POPULATION = 32


def cnf_mean(kind: str) -> nn.Module:
    return build_cnf_mean(
        kind,
        flow_layers=LAYERS,
        flow_hidden=HIDDEN,
        flow_init="xavier",
        stiffness=STIFFNESS,
        damping=DAMPING,
    )


def on_path(mean: Callable, mode: str) -> Callable:
    """``mean`` run on the kernel path ``mode`` (``numba`` or ``reference``)."""

    def call(obs: torch.Tensor) -> torch.Tensor:
        with kernels(mode):
            return mean(obs)

    return call


def interleaved(cands: dict[str, Callable[[], object]], number: int, rounds: int) -> dict:
    """Median CPU seconds per call of each candidate: ``timeit`` blocks of ``number`` calls on this
    thread's CPU clock, round-robin over the candidates (order reversed every other round)."""
    timers = {k: timeit.Timer(f, timer=time.thread_time) for k, f in cands.items()}
    times: dict[str, list[float]] = {k: [] for k in cands}
    for t in timers.values():  # warm-up (and the kernels' first-call compile or cache load)
        t.timeit(2)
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


def check_paths(mean: nn.Module) -> None:
    """The fast path's mean and its gradients equal the reference's (float32 round-off)."""
    obs = torch.randn(300, 12)
    results = []
    for mode in ("numba", "reference"):
        mean.zero_grad()
        with kernels(mode):
            u = mean(obs)
            u.square().sum().backward()
        results.append([u.detach(), *[p.grad.clone() for p in mean.parameters()]])
    for fast, ref in zip(*results, strict=True):
        assert torch.allclose(fast, ref, rtol=1e-4, atol=1e-4 * ref.abs().max()), "paths differ"
    mean.zero_grad()


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--figures", type=Path, help="the figures file (results/bench/...)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rounds = 7 if args.quick else 21

    mean_ti, mean_n = cnf_mean("cnf_ti"), cnf_mean("cnf_n")
    check_paths(mean_ti)
    check_paths(mean_n)
    mlp = nn.Sequential(
        nn.Linear(12, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, 6)
    )
    means = {
        MLP_KEY: (mlp, list(mlp.parameters())),
        "CNF-TI fast": (on_path(mean_ti, "numba"), list(mean_ti.parameters())),
        "CNF-N fast": (on_path(mean_n, "numba"), list(mean_n.parameters())),
        "CNF-TI reference": (on_path(mean_ti, "reference"), list(mean_ti.parameters())),
    }
    obs1 = torch.randn(1, 12)
    with torch.no_grad():
        rollout = interleaved(
            {k: (lambda f=f: f(obs1)) for k, (f, _) in means.items()}, number=200, rounds=rounds
        )
    update = {}
    for b in (128, 5000):
        obs = torch.randn(b, 12)
        cands = {k: fwd_bwd(f, p, obs) for k, (f, p) in means.items()}
        update[b] = interleaved(cands, number=max(1, 2000 // b), rounds=max(5, rounds // 2))
    population = bench_population(rounds)

    print(
        f"cnfctl controller bench: n=2, d=3, flow {LAYERS} layers x {HIDDEN}, torch "
        f"{torch.__version__}, 1 thread, load average {os.getloadavg()[0]:.1f}"
    )
    header = (
        f"{'mean action':<18} {'batch 1 no_grad':>16} {'b=128 fwd+bwd':>15} {'b=5000 fwd+bwd':>16}"
    )
    print(header)
    print("-" * len(header))
    for k in means:
        print(
            f"{k:<18} {rollout[k] * 1e6:>13.1f} us {update[128][k] * 1e3:>12.3f} ms "
            f"{update[5000][k] * 1e3:>13.2f} ms"
        )
    print()
    for k, v in population.items():
        print(f"population P={POPULATION}, R=1, {k:<24} {v * 1e6:>8.1f} us")
    print()
    r1 = rollout["CNF-TI fast"] / rollout[MLP_KEY]
    u128 = update[128]["CNF-TI fast"] / update[128][MLP_KEY]
    u5000 = update[5000]["CNF-TI fast"] / update[5000][MLP_KEY]
    results = [r1 <= ROLLOUT_MLP_X, u5000 <= UPDATE_MLP_X]
    print(
        f"CNF-TI: batch-1 mean action {r1:5.2f}x the MLP (target <= {ROLLOUT_MLP_X:g}x) "
        f"{verdict(results[0])}"
    )
    print(
        f"CNF-TI: batch-5000 fwd+bwd {u5000:5.2f}x the MLP (target <= {UPDATE_MLP_X:g}x) "
        f"{verdict(results[1])}"
    )
    print(f"CNF-TI: batch-128 fwd+bwd {u128:5.2f}x the MLP (no target)")
    for b, label in (
        (1, "batch-1 mean action"),
        (128, "batch-128 fwd+bwd"),
        (5000, "batch-5000 fwd+bwd"),
    ):
        t = rollout if b == 1 else update[b]
        print(
            f"CNF-TI: {label}: fast path {t['CNF-TI reference'] / t['CNF-TI fast']:5.1f}x "
            "faster than the reference"
        )
    print()
    print(f"targets passed: {sum(results)}/{len(results)}")
    record("bench/controllers.py", controller_figures(rollout, update, population), args.figures)


def controller_figures(rollout: dict, update: dict, population: dict) -> list[Figure]:
    """The figures of this bench (bench/figures.py) from its medians [s per call]."""
    times = {1: rollout, 128: update[128], 5000: update[5000]}
    out = []
    for b, key, label, target in (
        (1, "cnf_ti_batch1_vs_mlp", "CNF-TI mean action, batch 1, no grad,", ROLLOUT_MLP_X),
        (5000, "cnf_ti_batch5000_vs_mlp", "CNF-TI batch 5000 forward+backward", UPDATE_MLP_X),
        (128, "cnf_ti_batch128_vs_mlp", "CNF-TI batch 128 forward+backward", None),
    ):
        ti, mlp = times[b]["CNF-TI fast"], times[b][MLP_KEY]
        shown = _duration(ti) + " vs " + _duration(mlp)
        out.append(
            figure(
                key,
                f"{label} vs MLP [16, 16]",
                f"{ti / mlp:.2f}× ({shown})",
                ti / mlp,
                at_most=target,
            )
        )
    speedups = [times[b]["CNF-TI reference"] / times[b]["CNF-TI fast"] for b in times]
    out.append(
        figure(
            "cnf_ti_fast_vs_reference",
            "numba fast path vs the torch reference, CNF-TI (batch 1 / 128 / 5000)",
            " / ".join(f"{x:.1f}×" for x in speedups) + " faster",
            min(speedups),  # the value: the smallest of the three
        )
    )
    ti, ref = population["CNF-TI fast"], population["CNF-TI numpy reference"]
    out.append(
        figure(
            "population_cnf_ti",
            f"population mean, {POPULATION} parameter vectors × 1 env (ARS), CNF-TI",
            f"{_duration(ti)} (numpy reference {_duration(ref)})",
            ti,
            unit="s",
        )
    )
    return out


def _duration(seconds: float) -> str:
    """``107.7 µs`` below a millisecond, else three significant digits: ``1.99 ms``."""
    return f"{seconds * 1e6:.1f} µs" if seconds < 1e-3 else f"{seconds * 1e3:.3g} ms"


def bench_population(rounds: int) -> dict[str, float]:
    """One call of the population mean (P candidates, one observation each) for CNF-TI 2 x 16
    and the MLP [16, 16], fast path and numpy reference."""
    rng = np.random.default_rng(0)
    cands = {}
    for name, mean in (("CNF-TI", cnf_mean("cnf_ti")), ("MLP", _mlp_mean())):
        pop = PopulationMean(mean)
        w0 = torch.nn.utils.parameters_to_vector(mean.parameters()).detach().double().numpy()
        W = w0 + 0.1 * rng.normal(size=(POPULATION, pop.n_params))
        obs = 0.2 * rng.normal(size=(POPULATION, 1, 12))
        with kernels("numba"):
            fast = pop(W, obs)
        with kernels("reference"):
            assert np.allclose(fast, pop(W, obs), rtol=1e-9, atol=1e-9), "population paths differ"
        for mode, label in (("numba", "fast"), ("reference", "numpy reference")):
            cands[f"{name} {label}"] = lambda pop=pop, W=W, obs=obs, mode=mode: _pop_call(
                pop, W, obs, mode
            )
    return interleaved(cands, number=100, rounds=rounds)


def _pop_call(pop: PopulationMean, W: np.ndarray, obs: np.ndarray, mode: str) -> np.ndarray:
    with kernels(mode):
        return pop(W, obs)


def _mlp_mean() -> nn.Module:
    from cnfctl.learners.policies.means import MLPMean

    mean = MLPMean(12, 6, [HIDDEN, HIDDEN], "tanh")
    with torch.no_grad():
        mean.layers[-1].weight.normal_(0.0, 0.3)
    return mean


if __name__ == "__main__":
    main()

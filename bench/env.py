"""Speed of the dual-arm environment, measured side by side in one run (docs/environment.md;
targets: README, "Benchmarks").

Targets: ``env.step`` <= 1.5 x a bare ``stepSimulation()`` of the same scene driven by the same
torques, in each of the three scenarios below, and ``reset`` <= 5 % of a 250-step episode.

Three step scenarios, each timed in interleaved blocks of one episode (env block, bare block,
alternating order); the median of the per-pair ratios is reported (robust to a busy machine).
``hold`` is the environment's cost with the arms at rest; the other two its cost while the arms
move.

- ``hold``: zero action; the bare loop holds the torques the environment computes at the start
  (gravity compensation) with one ``setJointMotorControlArray`` per arm and a ``stepSimulation``.
  The arms rest, so the environment reuses its Jacobians and gravity torques (their joints move
  by less than ``kinematics_cache_tolerance``).
- ``scripted``: a recorded episode of the scripted inserter (arms moving, peg-socket contacts);
  the bare loop replays the very torques the environment applied at every step, so both run the
  same physics trajectory and the difference is the environment's own cost.
- ``random``: the same with random forces (N(0, 3 N) per component, like PPO exploration): arms
  always moving (Jacobians and gravity torques re-evaluated every step), few contacts.

Run: ``.venv/bin/python bench/env.py`` (``--quick`` for fewer repetitions). The figures are
recorded into results/bench/figures.json (bench/figures.py; ``--figures`` for another file), from
which scripts/bench_table.py writes the README's bench table.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from cnfctl.envs.dual_arm import ARM_JOINTS, DualArmPegInHoleEnv
from cnfctl.envs.scripted import ScriptedInserter

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import Figure, figure, record  # noqa: E402 - bench/ is not a package

STEP_TARGET = 1.5
RESET_TARGET = 0.05


def _bare_block(env: DualArmPegInHoleEnv, torques: list[np.ndarray]) -> float:
    """Seconds for len(torques) bare steps: set the given torques on both arms, stepSimulation."""
    cid = env.client
    arms = (env.bodies["socket_arm"], env.bodies["peg_arm"])
    set_motors, step, mode = pb.setJointMotorControlArray, pb.stepSimulation, pb.TORQUE_CONTROL
    t0 = time.perf_counter()
    for tau in torques:
        set_motors(arms[0], ARM_JOINTS, mode, forces=tau[0], physicsClientId=cid)
        set_motors(arms[1], ARM_JOINTS, mode, forces=tau[1], physicsClientId=cid)
        step(cid)
    return time.perf_counter() - t0


def _env_block(env: DualArmPegInHoleEnv, actions: list[np.ndarray]) -> float:
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return time.perf_counter() - t0


def _record(env: DualArmPegInHoleEnv, scenario: str, seed: int) -> tuple[list[Any], list[Any]]:
    """Actions of one episode and the torques the environment applied for them."""
    ctrl = ScriptedInserter()
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    actions, torques = [], []
    for _ in range(env.horizon):
        # "random" is exploration-like: Gaussian forces, std 3 N (clipped by the env)
        a = ctrl(obs) if scenario == "scripted" else rng.normal(0.0, 3.0, 6).astype(np.float32)
        torques.append([t.tolist() for t in env.held_torques(a)])
        actions.append(a)
        obs, *_ = env.step(a)
    return actions, torques


def compare_steps(
    env: DualArmPegInHoleEnv, scenario: str, reps: int, seed: int = 0
) -> tuple[float, float, float]:
    """(median env s/step, median bare s/step, median of the per-pair ratios) in ``scenario``."""
    n = env.horizon
    if scenario == "hold":
        env.reset(seed=seed)
        actions = [np.zeros(6, np.float32)] * n
        held = [t.tolist() for t in env.held_torques()]
        torques = [held] * n
    else:
        actions, torques = _record(env, scenario, seed)
    env_t, bare_t = [], []
    for r in range(reps):
        for which in ("env", "bare") if r % 2 == 0 else ("bare", "env"):
            env.reset(seed=seed)
            if which == "env":
                env_t.append(_env_block(env, actions) / n)
            else:
                bare_t.append(_bare_block(env, torques) / n)
    ratios = [a / b for a, b in zip(env_t, bare_t, strict=True)]
    return statistics.median(env_t), statistics.median(bare_t), statistics.median(ratios)


def compare_reset(env: DualArmPegInHoleEnv, reps: int) -> tuple[float, float]:
    """Median seconds of (reset, one 250-step zero-action episode), interleaved."""
    z = np.zeros(6, np.float32)
    resets, episodes = [], []
    for r in range(reps):
        t0 = time.perf_counter()
        env.reset(seed=r)
        resets.append(time.perf_counter() - t0)
        episodes.append(_env_block(env, [z] * env.horizon))
    return statistics.median(resets), statistics.median(episodes)


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--figures", type=Path, help="the figures file (results/bench/...)")
    args = parser.parse_args()
    reps = 5 if args.quick else 30
    env = DualArmPegInHoleEnv()
    print(f"dual-arm environment bench ({reps} interleaved blocks of {env.horizon} steps each)")
    env.reset(seed=0)
    _env_block(env, [np.zeros(6, np.float32)] * 50)  # warm-up
    figures = []
    for scenario in ("hold", "scripted", "random"):
        t_env, t_bare, ratio = compare_steps(env, scenario, reps)
        figures.append(step_figure(scenario, t_env, t_bare, ratio))
        print(
            f"  step [{scenario:8s}] env {t_env * 1e6:6.1f} us  bare {t_bare * 1e6:6.1f} us  "
            f"ratio {ratio:4.2f} (target <= {STEP_TARGET})  {_verdict(ratio <= STEP_TARGET)}  "
            f"-> {1 / t_env:,.0f} env steps/s"
        )
    t_reset, t_episode = compare_reset(env, reps)
    frac = t_reset / t_episode
    print(
        f"  reset            {t_reset * 1e3:6.2f} ms  episode {t_episode * 1e3:6.1f} ms  "
        f"ratio {frac:5.1%} (target <= {RESET_TARGET:.0%})  {_verdict(frac <= RESET_TARGET)}"
    )
    env.close()
    figures.append(
        figure(
            "reset_vs_episode",
            f"`reset` vs a {env.horizon}-step episode",
            f"{frac:.1%} ({t_reset * 1e3:.2f} ms vs {t_episode * 1e3:.1f} ms)".replace("%", " %"),
            frac,
            unit="%",
            at_most=RESET_TARGET,
        )
    )
    record("bench/env.py", figures, args.figures)


#: What each step scenario's figure is labelled in the table.
SCENARIOS = {
    "hold": "arms held",
    "scripted": "a scripted episode",
    "random": "random forces",
}


def step_figure(scenario: str, t_env: float, t_bare: float, ratio: float) -> Figure:
    """The figure of one step scenario (bench/figures.py)."""
    return figure(
        f"step_{scenario}",
        f"`env.step` vs bare `stepSimulation`, {SCENARIOS[scenario]}",
        f"{ratio:.2f}× ({t_env * 1e6:.1f} µs vs {t_bare * 1e6:.1f} µs)",
        ratio,
        at_most=STEP_TARGET,
    )


if __name__ == "__main__":
    main()

"""How a trained ARS policy moves from one evaluation start, and its flow's Jacobian there.

    python scripts/wide_start_trace.py RUN_FOLDER [RUN_FOLDER ...] [--seeds 1000001,1000000]

For each run folder (with ``model.zip`` of ``algo=ars``) and reset seed: the gap ``p_p − p_s``
and both forces (clipped to the action box) every 25 env steps of the deterministic episode,
its success and final distance; then ``J = dphi/dx`` of the flow at the start, at the socket's
and the peg's position (CNF-N, whose flow acts on each object's position) or at the start
error ``e = p_s − p_p`` (CNF-TI). Seeds 1000000 + j are the evaluation starts.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cnfctl.envs.dual_arm import DualArmPegInHoleEnv
from cnfctl.experiments.evaluation.evaluate import load_policy
from cnfctl.learners.search.population import PopulationMean
from cnfctl.runs import RunFolder


def trace(model, env, seed: int) -> None:
    obs, info = env.reset(seed=seed)
    start = obs.copy()
    for t in range(env.horizon):
        action, _ = model.predict(obs, deterministic=True)
        if t % 25 == 0:
            gap, u = obs[6:9] - obs[0:3], np.clip(action, -10, 10)
            print(
                f"  t={t:3d} gap=({gap[0]:+.3f} {gap[1]:+.3f} {gap[2]:+.3f}) m"
                f"  u_s=({u[0]:+5.1f} {u[1]:+5.1f} {u[2]:+5.1f}) N"
                f"  u_p=({u[3]:+5.1f} {u[4]:+5.1f} {u[5]:+5.1f}) N"
            )
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    print(f"  success {info['is_success']}, final distance {100 * info['distance']:.2f} cm")
    jacobians(model, start)


def jacobians(model, obs: np.ndarray) -> None:
    pop = PopulationMean(model.policy.mean, model.policy.searched())
    p = pop.unpack(model.weights.double().numpy()[None])
    ps, pp = obs[0:3].astype(np.float64), obs[6:9].astype(np.float64)
    points = {"e": ps - pp} if pop.kind == "cnf_ti" else {"p_s": ps, "p_p": pp}
    for name, x in points.items():
        _, J = pop.flow(p, x[None, None])
        rows = "; ".join(" ".join(f"{v:+.3f}" for v in row) for row in J[0, 0])
        print(f"  J at {name} = [{rows}]  (rows: phi_x, phi_y, phi_z)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--seeds", default="1000001,1000000")
    args = ap.parse_args()
    env = DualArmPegInHoleEnv()
    for run in args.runs:
        model = load_policy(RunFolder(run).model, "ars")
        for seed in (int(s) for s in args.seeds.split(",")):
            print(f"{run} reset(seed={seed}):")
            trace(model, env, seed)


if __name__ == "__main__":
    main()

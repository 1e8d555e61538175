"""The relative start of the +z Table I cells over an episode: does a policy approach from above?

    python scripts/plus_z_trace.py RUN [RUN ...] [--offset 0.25] [--horizon 600] > trace.txt

For each exported run folder (its ``model.zip``, learner from the folder) and trial j < 5 of the
cell +offset (``reset(seed=j, options={"offset": offset})``, best-effort starts, the paper's rule,
as `cnfctl eval-offsets`): every 25 steps the lateral gap |(e_x, e_y)| and the vertical gap e_z
of ``e = p_p - p_s`` (peg tip over the hole's bottom centre, m; the socket's rim is 0.05 above
it, docs/environment.md), and e_z when the lateral gap first comes within 0.11 m, where the peg
meets the socket's outside wall unless its tip is above the rim (e_z > +0.05). ``--horizon``
runs the episodes past the paper's 250 steps (``env.horizon``), to see where a miss at the last
step was going; "inserted" is then judged at that horizon.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from cnfctl.config import load_defaults
from cnfctl.envs.factory import make_env
from cnfctl.learners.registry import algo_of, load_policy
from cnfctl.runs import RunFolder


def trace(model, env, seed: int, offset: float) -> str:
    obs, _ = env.reset(seed=seed, options={"offset": offset})
    cols, at_wall, info = [], None, {}
    for t in range(env.horizon):
        e = obs[6:9] - obs[0:3]
        lateral = float(np.hypot(e[0], e[1]))
        if at_wall is None and lateral <= 0.11:
            at_wall = float(e[2])
        if t % 25 == 0:
            cols.append(f"{t:3d}: {lateral:.3f}/{e[2]:+.3f}")
        obs, _, terminated, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
        if terminated or truncated:
            break
    ok = "inserted" if info.get("is_success") else "missed  "
    wall = "never" if at_wall is None else f"{at_wall:+.3f}"
    return f"  trial {seed}  {ok}  e_z at 0.11 m: {wall}  | " + "  ".join(cols)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--offset", type=float, default=0.25)
    parser.add_argument(
        "--horizon", type=int, default=None, help="env steps (default: env.horizon)"
    )
    args = parser.parse_args(argv)
    env_cfg = load_defaults("env/dual_arm")
    env_cfg["start"] = "best_effort"
    if args.horizon is not None:
        env_cfg["horizon"] = args.horizon
    env = make_env(env_cfg)
    print(f"+z cell {args.offset:.2f} m, {env.horizon} steps; columns: step: lateral gap / e_z [m]")
    try:
        for run in args.runs:
            model = load_policy(RunFolder(run).model, algo_of(run))
            print(run.as_posix())
            for j in range(5):
                print(trace(model, env, j, args.offset))
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

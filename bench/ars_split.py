"""Where an ARS CNF-TI epoch's time goes, against bench/train.py's bare environment, side by side.

    .venv/bin/python bench/ars_split.py [--reps 3]

One model and its 32 envs (conf/algo/ars.yaml: one epoch = one update of 16 directions, 32
episodes of 250 steps), as `cnfctl train policy=cnf_ti algo=ars` builds them. Each repetition
times one ARS epoch (after a warm-up epoch), then the bare environment of bench/train.py (the same
envs stepped with zero actions, as many steps), with every ``env.step`` and every
``stepSimulation`` timed inside both. Printed per repetition: the ratio bench/train.py reports
(ARS rate / bare rate), the epoch's time in ``env.step`` (of it ``stepSimulation``) and outside it
(the learner: population call, rollout bookkeeping, resets, update), and the same split of the
bare loop. The timers only wrap calls: the numbers the learner computes are unchanged.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import torch

import cnfctl.envs.dual_arm as dual_arm

sys.path.insert(0, str(Path(__file__).resolve().parent))

from train import Job, bare_env_rate, config, load_note  # noqa: E402

#: Seconds spent in ``env.step`` and in ``stepSimulation``, and env steps, since the last reset.
SPENT = {"step": 0.0, "sim": 0.0, "n": 0}


def instrument(envs: list[Any]) -> None:
    """Time every ``env.step`` of ``envs`` and every ``stepSimulation`` into :data:`SPENT`."""
    simulate = dual_arm._stepSimulation

    def timed_sim(cid: int) -> None:
        t0 = time.perf_counter()
        simulate(cid)
        SPENT["sim"] += time.perf_counter() - t0

    dual_arm._stepSimulation = timed_sim
    for env in envs:
        step = env.step

        def timed_step(action: Any, step: Any = step) -> Any:
            t0 = time.perf_counter()
            out = step(action)
            SPENT["step"] += time.perf_counter() - t0
            SPENT["n"] += 1
            return out

        env.step = timed_step


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3, help="repetitions (default 3)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    job = Job(config("policy=cnf_ti", "algo=ars", "train.progress=false"))
    instrument(job.vec_env.envs)
    job.epoch_rate()  # warm-up
    print(f"ARS CNF-TI epoch vs the bare environment; {load_note()}")
    for rep in range(1, args.reps + 1):
        SPENT.update(step=0.0, sim=0.0, n=0)
        t0 = time.perf_counter()
        rate = job.epoch_rate()
        total, step, sim, n = time.perf_counter() - t0, SPENT["step"], SPENT["sim"], SPENT["n"]
        SPENT.update(step=0.0, sim=0.0, n=0)
        bare = bare_env_rate(job.vec_env, n)
        print(
            f"rep {rep}: ARS {rate:.0f} steps/s, bare {bare:.0f}, ratio {rate / bare:.2f} | "
            f"ARS epoch {total:.1f} s: env.step {step:.1f} s ({step / total:.0%}; stepSimulation "
            f"{sim:.1f} s), outside env.step {total - step:.1f} s ({(total - step) / total:.0%}) | "
            f"bare {SPENT['n']} steps: env.step {SPENT['step']:.1f} s (stepSimulation "
            f"{SPENT['sim']:.1f} s) | ratio if nothing ran outside env.step: "
            f"{SPENT['step'] / step:.2f}"
        )
    job.vec_env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

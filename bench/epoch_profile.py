"""Where one training epoch's time goes: cProfile over one epoch of ARS and PPO, CNF-TI and NN.

    .venv/bin/python bench/epoch_profile.py [--out results/bench/epoch_profile.md]

Each loop is built as `cnfctl train` builds it (bench/train.py's ``Job``: the policy's learner at
its conf defaults), runs one warm-up epoch (numba kernels load, caches fill), then one profiled
epoch. The function times (``tottime``) are summed into the parts a speed-up would address: the
physics (PyBullet's ``stepSimulation``), PyBullet's other calls (joint states, Jacobians, inverse
dynamics, motor commands), the environment's own Python (cnfctl/envs/), the policy's mean and
the flow (cnfctl/core/, means, policies, population, numba kernels), torch, the learner
(stable-baselines3, sb3-contrib, cnfctl/learners/ otherwise), and the rest. The Markdown summary
names the machine, the commit and the ten costliest functions of each loop.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
from collections import Counter
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import Job, config  # noqa: E402 - bench/ is not a package

from cnfctl import runs  # noqa: E402
from cnfctl.experiments.inspection.report import machine_description  # noqa: E402

LOOPS = {
    "ARS CNF-TI": ("algo=ars", "policy=cnf_ti"),
    "ARS NN": ("algo=ars", "policy=nn"),
    "PPO CNF-TI": ("algo=ppo", "policy=cnf_ti"),
    "PPO NN": ("algo=ppo", "policy=nn"),
}
#: (part, test on ``file:function`` of a profiled function), the first that matches wins.
PARTS = (
    ("physics (stepSimulation)", lambda f: "pybullet.stepSimulation" in f),
    ("PyBullet's other calls", lambda f: "pybullet." in f),
    ("environment Python", lambda f: "/cnfctl/envs/" in f),
    ("policy mean and flow", lambda f: any(k in f for k in _POLICY)),
    ("torch", lambda f: "/torch/" in f or "torch._C" in f or "method 'run_backward'" in f),
    ("learner", lambda f: any(k in f for k in ("stable_baselines3", "sb3_contrib", "/learners/"))),
    ("the rest", lambda f: True),
)
_POLICY = ("/cnfctl/core/", "means.py", "policies.py", "population.py", "numba")


def name_of(key: tuple[str, int, str]) -> str:
    """``file:line(function)`` of a pstats key, or ``{built-in …}`` as pstats prints it."""
    file, line, func = key
    return func if file == "~" else f"{file}:{line}({func})"


def part_of(name: str) -> str:
    return next(part for part, test in PARTS if test(name))


def profile_epoch(overrides: tuple[str, ...]) -> tuple[pstats.Stats, int]:
    """Stats of one epoch after a warm-up one, and the env steps it took."""
    cfg = config(*overrides, "train.progress=false", "train.workers=1")  # profiled: one process
    torch.set_num_threads(int(cfg["train"]["torch_threads"]))  # as a run sets it
    job = Job(cfg)
    job.epoch_rate()
    steps0 = job.model.num_timesteps
    prof = cProfile.Profile()
    prof.enable()
    job.epoch_rate()
    prof.disable()
    steps = job.model.num_timesteps - steps0
    job.vec_env.close()
    return pstats.Stats(prof), int(steps)


def summary(stats: pstats.Stats) -> tuple[Counter, list[tuple[float, str]]]:
    """Seconds per part, and (seconds, function) of every function, costliest first."""
    parts: Counter = Counter()
    funcs = []
    for key, (_, _, tottime, _, _) in stats.stats.items():  # type: ignore[attr-defined]
        name = name_of(key)
        parts[part_of(name)] += tottime
        funcs.append((tottime, name))
    return parts, sorted(funcs, reverse=True)


def shorter(name: str) -> str:
    """A function's name without the machine's folders (site-packages/…, cnfctl/…)."""
    for marker in ("site-packages/", "/cnfctl/"):
        if marker in name:
            head = "cnfctl/" if marker == "/cnfctl/" else ""
            return head + name.split(marker, 1)[1]
    return name


def markdown(results: dict[str, tuple[Counter, list, int]]) -> str:
    total = {loop: sum(parts.values()) for loop, (parts, _, _) in results.items()}
    lines = [
        "# Where an epoch's time goes",
        "",
        f"`.venv/bin/python bench/epoch_profile.py` at commit {runs.git_commit()[:12]} on "
        f"{machine_description()}: one profiled epoch after a warm-up one, each learner and "
        "policy at its conf defaults (cProfile's own overhead included). Share of the epoch's "
        "profiled time per part; the ratio physics / all is what the loop would run at against "
        "the bare physics.",
        "",
        "| part | " + " | ".join(results) + " |",
        "| --- | " + " | ".join("---:" for _ in results) + " |",
    ]
    for part, _ in PARTS:
        cells = [
            f"{100 * parts[part] / total[loop]:.0f} %" for loop, (parts, _, _) in results.items()
        ]
        lines.append(f"| {part} | " + " | ".join(cells) + " |")
    lines.append(
        "| env steps, seconds | "
        + " | ".join(f"{steps}, {total[loop]:.1f} s" for loop, (_, _, steps) in results.items())
        + " |"
    )
    for loop, (_, funcs, _) in results.items():
        lines += ["", f"## {loop}: the ten costliest functions (own time)", ""]
        lines += [
            f"- {t:.2f} s ({100 * t / total[loop]:.0f} %) `{shorter(f)}`" for t, f in funcs[:10]
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/bench/epoch_profile.md"))
    args = parser.parse_args(argv)
    results = {}
    for loop, overrides in LOOPS.items():
        stats, steps = profile_epoch(overrides)
        parts, funcs = summary(stats)
        results[loop] = (parts, funcs, steps)
        print(f"{loop}: {steps} env steps, {sum(parts.values()):.1f} s profiled", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(markdown(results))
    print(f"summary: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

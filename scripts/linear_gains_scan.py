"""Linear consensus (CNF-TI with an identity flow) at hand-set per-axis gains, through the same
starts as the learned policies: the 20 evaluation starts and the 12 Table I cells (5 trials each,
the paper's start rule). What an ARS run started at ``flow.axis_gains=K`` begins from.

    python scripts/linear_gains_scan.py "1000,1000,50" "1000,1000,100" [...] > table.md

Deterministic; episode j of the evaluation starts from ``reset(seed=1000000 + j)`` (conf/train),
trial j of a Table I cell from ``reset(seed=j, options={"offset": ±z})`` (conf/eval_offsets).
"""

from __future__ import annotations

import sys

from omegaconf import OmegaConf

from cnfctl.config import compose, load_defaults
from cnfctl.envs.factory import make_env
from cnfctl.envs.scripted import LinearConsensus
from cnfctl.experiments.evaluation.references import Reference
from cnfctl.learners.heldout import rollouts


def scan(gains: list[float], env, train: dict, offsets: dict) -> list[str]:
    """One Markdown row: evaluation starts inserted, the final distances of those missed (a
    miss at >= 9 cm ends beside the socket, against its outside wall), then the +z and -z cells."""
    ref = Reference(
        "linear", LinearConsensus(k=gains, c=load_defaults("references")["linear_best"]["c"])
    )
    first = int(train["eval_seed"])
    ev = rollouts(ref, [env], range(first, first + int(train["eval_episodes"])))
    cells = []
    for sign in offsets["directions"]:
        for off in offsets["offsets"]:
            seeds = range(int(offsets["seed"]), int(offsets["seed"]) + int(offsets["trials"]))
            eps = rollouts(ref, [env], seeds, sign * off)
            cells.append(sum(e["success"] for e in eps))
    half = len(offsets["offsets"])
    return [
        ", ".join(f"{g:g}" for g in gains),
        f"{sum(e['success'] for e in ev)}/{len(ev)}",
        " ".join(f"{100 * e['distance']:.1f}" for e in ev if not e["success"]) or "none",
        " ".join(map(str, cells[:half])),
        " ".join(map(str, cells[half:])),
        str(sum(cells)),
    ]


def main(argv: list[str]) -> int:
    env_cfg = load_defaults("env/dual_arm")
    env_cfg["start"] = "best_effort"
    train = OmegaConf.to_container(compose("train", [])["train"], resolve=True)
    offsets = load_defaults("eval_offsets")
    env = make_env(env_cfg)
    print(
        "| K = diag(k_x, k_y, k_z) [N/m] | evaluation starts | misses' final distance [cm] "
        "| Table I +z (0.05 … 0.30 m) | Table I −z | Table I of 60 |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    try:
        for arg in argv:
            print(
                "| "
                + " | ".join(scan([float(x) for x in arg.split(",")], env, train, offsets))
                + " |"
            )
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The table ``cnfctl train`` prints when its runs end: one row per run (docs/experiments.md)."""

from __future__ import annotations

from collections.abc import Sequence

from cnfctl.learners.loop import RunResult
from cnfctl.runs import RunFolder


def learner_of(result: RunResult) -> str:
    """The learner (``algo.name``: ppo, ars, cma) of a run, from its folder's ``config.yaml``;
    ``-`` if the run never wrote one."""
    cfg = RunFolder(result.run_dir).read_config() if result.run_dir else None
    algo = (cfg or {}).get("algo") if isinstance(cfg, dict) else None
    return str(algo.get("name", "-")) if isinstance(algo, dict) else "-"


def summary_table(results: Sequence[RunResult]) -> str:
    """Plain-text table: policy, learner, seed, run id, status, final eval success/return,
    wall clock (the learner from the run folder's ``config.yaml``: :func:`learner_of`)."""
    head = (
        "policy",
        "learner",
        "seed",
        "run id",
        "status",
        "eval success",
        "eval return",
        "epochs",
        "wall clock",
    )
    rows = [head]
    for r in results:
        rows.append(
            (
                r.policy,
                learner_of(r),
                str(r.seed),
                r.run_id,
                r.status,
                "-" if r.eval_success_rate is None else f"{r.eval_success_rate:.2f}",
                "-" if r.eval_return is None else f"{r.eval_return:.1f}",
                str(r.epochs),
                f"{r.wall_clock_s:.0f} s",
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    notes = [
        f"{r.run_id}: {r.status} — {r.message}"
        for r in results
        if r.status != "FINISHED" and r.message
    ]
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"

"""`cnfctl study --dry-run` prints the study's projected wall clock from the exported runs'
measured wall clock (cnfctl/experiments/study/projection.py), and beside it the study's floor
(its env steps at the bare environment's rate), through the real entry point."""

from __future__ import annotations

import json
import os

from conftest import CNFCTL, run_command


def test_dry_run_projects_the_study_from_the_measured_runs(tmp_path):
    runs = tmp_path / "results" / "runs" / "cnf_ti"
    for seed, wall in ((0, 600.0), (1, 1200.0)):
        (runs / f"seed{seed}").mkdir(parents=True)
        (runs / f"seed{seed}" / "final.json").write_text(json.dumps({"wall_clock_s": wall}))
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path}/mlflow.db"}
    proc = run_command(
        [CNFCTL, "study", "--dry-run", "results=results", "only=[cnf_ti]", "seeds=0..2"],
        tmp_path,
        env,
        300,
    )
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout.splitlines()
    assert "cnf_ti/seed0         done (exported)" in out and "cnf_ti/seed2         new run" in out
    row = next(ln for ln in out if ln.startswith("cnf_ti "))
    assert row.split() == ["cnf_ti", "10", "2", "15.0", "m"]  # 10 planned seeds, 2 measured
    assert next(ln for ln in out if ln.startswith("cnf_n ")).split()[-1] == "n/a"
    # from scratch: 10 runs x 900 s on 2 jobs = 1.25 h; this sitting: seed 2 alone, 0.12 h
    (last,) = [ln for ln in out if ln.startswith("projection")]
    assert "2 job(s) in parallel" in last and "from scratch 1.25 h, this sitting 0.12 h" in last
    assert "not counted: cnf_n, nn, linear" in last
    # the floor: every planned run's env steps at the bare environment's rate measured here,
    # on 2 jobs; the projection from scratch (1.25 h) over it
    (floor,) = [ln for ln in out if ln.startswith("floor: ")]
    steps, rate = (
        float(floor.split()[1]),
        float(floor.split("environment's ")[1].split()[0].replace(",", "")),
    )
    hours = float(floor.split("in parallel: ")[1].split(" h")[0])
    assert abs(hours - steps / rate / 2 / 3600) < 0.01 and rate > 100
    ratio = float(floor.split("projected / floor = ")[1].rstrip("x"))
    assert abs(ratio - 1.25 / (steps / rate / 2 / 3600)) < 0.02
    assert not (tmp_path / "results" / "study.json").exists()  # a dry run writes nothing

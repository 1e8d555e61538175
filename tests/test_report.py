"""`cnfctl report` over run folders: curves, table and export."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from cnfctl import report


def fake_run(folder: Path, policy: str, seed: int, success: list[float]) -> None:
    folder.mkdir(parents=True)
    rows = ["epoch,env_steps,return_mean,success_rate"]
    rows += [f"{i + 1},{(i + 1) * 5000},{-40 + 10 * s},{s}" for i, s in enumerate(success)]
    (folder / "metrics.csv").write_text("\n".join(rows) + "\n")
    (folder / "config.yaml").write_text(f"seed: {seed}\n")
    (folder / "command.txt").write_text(f"cnfctl train policy={policy} seed={seed}\n")
    final = {
        "policy": policy,
        "seed": seed,
        "eval_success_rate": success[-1],
        "env_steps": 5000 * len(success),
        "env_steps_per_s": 1000.0,
    }
    (folder / "final.json").write_text(json.dumps(final))


def test_report_exports_and_summarises(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    fake_run(runs / "a", "cnf_ti", 0, [0.0, 0.5, 1.0])
    fake_run(runs / "b", "cnf_ti", 1, [0.0, 0.0, 0.5])
    fake_run(runs / "c", "nn", 0, [0.0, 0.0, 0.0])
    fake_run(runs / "d", "cnf_ti", 2, [0.0, 1.0, 1.0])
    export = tmp_path / "results"
    res = subprocess.run(
        [sys.executable, "-m", "cnfctl.cli", "report", str(runs), "--export", str(export)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    assert (export / "cnf_ti" / "seed1" / "metrics.csv").is_file()
    assert (export / "learning_curves.png").stat().st_size > 10_000
    text = (export / "README.md").read_text()
    assert "| cnf_ti | 0 | 2 |" in text  # first insertion in epoch 2
    assert "| nn | 0 | never |" in text
    assert "cnfctl train policy=nn seed=0" in text
    # per policy: seeds above 90 % final eval success, median steps to 90 % training success
    # cnf_ti: 90 % first reached at 15000, never, 10000 env steps -> median 15000
    assert "| cnf_ti | 3 | 2 | 1.5e+04 |" in text
    assert "| nn | 1 | 0 | not reached |" in text
    recs = report.load_runs(export)
    assert [(r.policy, r.seed) for r in recs] == [
        ("cnf_ti", 0),
        ("cnf_ti", 1),
        ("cnf_ti", 2),
        ("nn", 0),
    ]
    np.testing.assert_allclose(recs[0].column("success_rate"), [0.0, 0.5, 1.0])


def test_report_on_empty_folder_is_one_line_error(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "cnfctl.cli", "report", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode == 2
    assert res.stderr.strip().startswith("error: no finished training runs")
    assert len(res.stderr.strip().splitlines()) == 1

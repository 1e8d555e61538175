"""Replay every exported run of study entries on the 20 evaluation starts and commit the episodes
beside each run (results/README.md, "Where each entry still fails").

    python scripts/replay_runs.py results cnf_n_yxz_ars [more entries]

For each ``results/runs/<entry>/seed<k>/`` with a ``model.zip`` and no replay yet: ``cnfctl play
<run> --episodes 20 seed=1000000 gif_every=1000`` into a scratch folder, whose ``episodes.csv``
becomes the run's ``replay_episodes.csv`` (cnfctl.runs.REPLAY). Deterministic actions, the same
starts as the final evaluation (``reset(seed=1000000 + j)``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from cnfctl import runs
from cnfctl.outputs import EPISODES

CNFCTL = str(Path(sys.executable).with_name("cnfctl"))


def replay(run: Path) -> Path:
    out = run / runs.REPLAY
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [CNFCTL, "play", str(run), "--episodes", "20", "--out", tmp]
        subprocess.run([*cmd, "seed=1000000", "gif_every=1000"], check=True)
        shutil.copyfile(Path(tmp) / EPISODES, out)
    return out


def main(argv: list[str]) -> int:
    results, entries = Path(argv[0]), argv[1:]
    for entry in entries:
        for run in sorted((results / "runs" / entry).glob("seed*")):
            if (run / runs.MODEL).is_file() and not (run / runs.REPLAY).is_file():
                print(f"replayed: {replay(run)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

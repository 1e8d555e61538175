"""Loading a run never unpickles it (docs/learning.md, "Loading a run without unpickling it"):
a model.zip whose pickled ``data`` entry would run a shell command is loaded safely by every
command that loads runs (play, eval-heldout, eval-offsets, verify, train --resume), which never
runs it; what only unpickling could load is refused in one line naming the file and
``trust=true``; ``trust=true`` is SB3's own load. Committed models load to the same policy."""

from __future__ import annotations

import base64
import json
import os
import pickle
import shlex
import shutil
import subprocess
import zipfile
from pathlib import Path

import conftest
import numpy as np
import pytest
from conftest import QUICK_END, TINY, run_cli

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

REPO = Path(__file__).resolve().parent.parent
#: A committed run of each learner kind (ARS: the recipe's; PPO: the paper's learner).
COMMITTED = {
    "ars": REPO / "results" / "runs" / "cnf_ti_fixed_kz150_ars" / "seed0",
    "ppo": REPO / "results" / "runs" / "cnf_ti_fixed_kz150_gains_ppo" / "seed0",
}


class _Shell:
    """Unpickled, runs ``command`` in a shell (what a crafted model.zip can do)."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self) -> tuple:
        return (os.system, (self.command,))


def touch_payload(marker: Path) -> bytes:
    """A pickle whose unpickling creates ``marker`` through a shell command."""
    return pickle.dumps(_Shell(f"touch {shlex.quote(str(marker))}"))


def rewrite_zip(path: Path, **members: bytes) -> None:
    """Replace (or add) members of the zip ``path``."""
    with zipfile.ZipFile(path) as z:
        old = {n: z.read(n) for n in z.namelist()}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, raw in {**old, **members}.items():
            z.writestr(name, raw)


def plant(model_zip: Path, marker: Path, entry: str = "ep_info_buffer") -> None:
    """Make ``model_zip``'s ``data`` entry ``entry`` a pickle that creates ``marker`` when SB3
    loads it (SB3 stores what JSON cannot hold cloudpickled, base64, under ``:serialized:``)."""
    with zipfile.ZipFile(model_zip) as z:
        data = json.loads(z.read("data"))
    blob = base64.b64encode(touch_payload(marker)).decode()
    data[entry] = {":type:": "<class 'collections.deque'>", ":serialized:": blob}
    rewrite_zip(model_zip, data=json.dumps(data).encode())


def crafted_run(tmp: Path, kind: str = "ars") -> tuple[Path, Path]:
    """A copy of a committed run below ``tmp/crafted/`` with a planted model.zip, and the
    marker file its pickle would create."""
    folder = tmp / "crafted" / kind / "seed0"
    shutil.copytree(COMMITTED[kind], folder)
    marker = tmp / "PWNED"
    plant(folder / "model.zip", marker)
    return folder, marker


def one_line(proc: subprocess.CompletedProcess, *needles: str) -> None:
    """Exit 2, one line on stderr, no traceback, naming every needle."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


# ----------------------------------------------------------------------------- in-process


def test_committed_models_load_without_unpickling_to_the_policy_sb3_loads(monkeypatch):
    from cnfctl import trust
    from cnfctl.learners.registry import algo_of, load_policy

    obs = np.random.default_rng(0).normal(size=(8, 12)).astype(np.float32) * 0.3
    for folder in COMMITTED.values():
        model_zip = folder / "model.zip"
        monkeypatch.delenv(trust.ENV, raising=False)
        safe = load_policy(model_zip, algo_of(folder))
        monkeypatch.setenv(trust.ENV, "1")
        sb3 = load_policy(model_zip, algo_of(folder))
        a, b = safe.predict(obs, deterministic=True)[0], sb3.predict(obs, deterministic=True)[0]
        assert np.array_equal(a, b), folder
        sa, sb = safe.policy.state_dict(), sb3.policy.state_dict()
        assert sa.keys() == sb.keys() and all((sa[k] == sb[k]).all() for k in sa)


def test_a_planted_data_entry_is_never_unpickled(tmp_path, monkeypatch):
    from cnfctl import trust
    from cnfctl.learners.registry import algo_of, load_policy

    monkeypatch.delenv(trust.ENV, raising=False)
    folder, marker = crafted_run(tmp_path, "ppo")
    load_policy(folder / "model.zip", algo_of(folder))
    assert not marker.exists()


def test_tensors_that_are_other_pickles_are_refused_naming_trust(tmp_path, monkeypatch):
    from cnfctl import trust
    from cnfctl.learners.registry import algo_of, load_policy

    monkeypatch.delenv(trust.ENV, raising=False)
    folder, marker = crafted_run(tmp_path, "ars")
    rewrite_zip(folder / "model.zip", **{"policy.pth": touch_payload(marker)})
    with pytest.raises(trust.Untrusted, match=r"policy\.pth.*trust=true"):
        load_policy(folder / "model.zip", algo_of(folder))
    assert not marker.exists()


def test_rng_states_round_trip_through_json():
    import random

    import torch

    from cnfctl.rng import rng_state, set_rng_state

    state = json.loads(json.dumps(rng_state()))
    first = (torch.rand(3), np.random.rand(3), random.random(), np.random.randn())
    set_rng_state(state)
    again = (torch.rand(3), np.random.rand(3), random.random(), np.random.randn())
    assert torch.equal(first[0], again[0]) and np.array_equal(first[1], again[1])
    assert first[2:] == again[2:]


# ----------------------------------------------------------------------------- the commands

#: Every command that loads a finished run's model.zip, on the crafted run (RUN: its folder,
#: RUNS: the folder of run folders holding it), as short as it can be.
COMMANDS = {
    "play": ["play", "RUN", "env.horizon=20", "out=play"],
    "eval-heldout": [
        "eval-heldout",
        "runs_dir=RUNS",
        "train.heldout_episodes=2",
        "env.horizon=20",
        "out=heldout",
    ],
    "eval-offsets": ["eval-offsets", "runs_dir=RUNS", "trials=1", "offsets=[0.05]", "out=off"],
    "verify": ["verify", "RUN", "epochs=1", "progress=false"],
}


def _args(command: list[str], folder: Path) -> list[str]:
    runs_dir = folder.parents[1]
    return [a.replace("RUNS", str(runs_dir)).replace("RUN", str(folder)) for a in command]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_no_command_runs_the_planted_pickle(tmp, name):
    folder, marker = crafted_run(tmp)
    proc = run_cli(tmp, *_args(COMMANDS[name], folder), timeout=900)
    assert not marker.exists(), f"{name} unpickled the planted entry"
    assert proc.returncode in (0, 1), proc.stderr  # verify: 1 only for a mismatch
    assert "Traceback" not in proc.stderr, proc.stderr


def test_trust_true_is_sb3s_own_load(tmp):
    folder, marker = crafted_run(tmp)
    proc = run_cli(tmp, "play", str(folder), "env.horizon=20", "out=play", "trust=true")
    assert proc.returncode == 0, proc.stderr
    assert marker.exists(), "trust=true did not use SB3's load"


def test_play_refuses_a_model_only_unpickling_could_load(tmp):
    folder, marker = crafted_run(tmp)
    rewrite_zip(folder / "model.zip", **{"policy.pth": touch_payload(marker)})
    proc = run_cli(tmp, "play", str(folder), "env.horizon=20", "out=play")
    one_line(proc, str(folder / "model.zip"), "trust=true")
    assert not marker.exists()


# ----------------------------------------------------------------------------- train --resume


@pytest.fixture
def stopped_run(tmp: Path) -> Path:
    """A tiny PPO run stopped by SIGTERM after its second checkpoint: its run folder."""
    budget = [*TINY, "train.epochs=6", "train.checkpoint_every=1", "env.horizon=40", *QUICK_END]
    return conftest.stopped_run(tmp, *budget)


def _last(folder: Path) -> Path:
    return max((folder / "checkpoints").glob("epoch_*"))


def test_resume_never_runs_a_planted_pickle(tmp, stopped_run):
    marker = tmp / "PWNED"
    plant(_last(stopped_run) / "model.zip", marker)
    proc = run_cli(tmp, "train", "--resume", stopped_run.name, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert not marker.exists()
    assert (stopped_run / "final.json").is_file()


def test_resume_refuses_pickled_rng_states_unless_trusted(tmp, stopped_run):
    marker, last = tmp / "PWNED", _last(stopped_run)
    states = json.loads((last / "rng.json").read_text())
    (last / "rng.json").unlink()
    (last / "rng.pkl").write_bytes(touch_payload(marker))
    proc = run_cli(tmp, "train", "--resume", stopped_run.name)
    one_line(proc, str(last / "rng.pkl"), "trust=true")
    assert not marker.exists() and not (stopped_run / "final.json").exists()
    (last / "rng.pkl").write_bytes(pickle.dumps(states))  # a checkpoint of the older format
    proc = run_cli(tmp, "train", "--resume", stopped_run.name, "trust=true", timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (stopped_run / "final.json").is_file()


def test_the_selection_state_is_compact_and_bit_exact() -> None:
    """algo.select's snapshots go into a search's model.zip as JSON
    (cnfctl/learners/search/model_zip.py): read back bit for bit, including values a decimal
    repr would round, at about 4/3 of the tensors' own bytes (base64), not 8 times them."""
    import json

    import torch

    from cnfctl.learners.search.model_zip import decode_selection, encode_selection

    g = torch.Generator().manual_seed(0)
    snaps = [(5 * k, torch.randn(1000, generator=g, dtype=torch.float64)) for k in range(20)]
    snaps[0][1][0] = 1e-310  # subnormal
    best = {"score": [0.9, -31.0], "weights": snaps[3][1].clone(), "epoch": 15}
    sel = {"snapshots": snaps, "best": best}
    text = json.dumps(encode_selection(sel))
    back = decode_selection(json.loads(text))
    assert [e for e, _ in back["snapshots"]] == [e for e, _ in snaps]
    for (_, w), (_, v) in zip(back["snapshots"], snaps, strict=True):
        assert w.dtype == v.dtype and torch.equal(w, v)
    assert torch.equal(back["best"]["weights"], best["weights"]) and back["best"]["epoch"] == 15
    raw = 21 * 1000 * 8
    assert len(text) < 1.4 * raw

"""The help texts, as a user reads them (`cnfctl … --help` in a subprocess): every learner named,
no claim the results contradict, flags without a ``<bool>`` type, defaults read from conf/,
units, and usage lines in plain words."""

from __future__ import annotations

import re

import pytest
from conftest import CNFCTL, run_command

from cnfctl.config import load_defaults

# every test reads the help texts of the module fixture: one worker runs them all (`make test`:
# --dist loadgroup), so each `--help` subprocess runs once
pytestmark = pytest.mark.xdist_group("help")

COMMANDS = [
    [],
    ["train"],
    ["tune"],
    ["report"],
    ["study"],
    ["eval-offsets"],
    ["play"],
    ["ui"],
    ["demo", "pointmass"],
    ["demo", "dualarm"],
]


def help_of(*command: str) -> str:
    proc = run_command(
        [CNFCTL, *command, "--help"],
        timeout=120,
        env={"COLUMNS": "200", "PATH": "/usr/bin:/bin", "TERM": "dumb"},
    )
    assert proc.returncode == 0, proc.stderr
    return " ".join(proc.stdout.split())  # one line: the terminal's wrapping undone


@pytest.fixture(scope="module")
def helps() -> dict[str, str]:
    return {" ".join(c) or "cnfctl": help_of(*c) for c in COMMANDS}


def test_no_flag_reads_bool_and_usage_is_plain(helps: dict[str, str]) -> None:
    for name, text in helps.items():
        assert "<bool>" not in text, name
        assert re.search(r"\{[A-Za-z_]+\}", text) is None, name  # no {RUN}
    assert "Usage: cnfctl play [OPTIONS] RUN [overrides]..." in helps["play"]
    assert "--dry-run" in helps["study"] and "--mlflow --no-mlflow" in helps["report"]


def test_every_learner_is_named_and_nothing_false_is_claimed(helps: dict[str, str]) -> None:
    for name in ("cnfctl", "train"):
        for learner in ("algo=ppo", "algo=ars", "algo=cma"):
            assert learner in helps[name], (name, learner)
    assert "algo=ars" in helps["tune"] and "algo=cma" in helps["tune"]
    assert "short PPO runs" not in helps["tune"]
    # the default is the best verified setting (results/README.md); the paper's is a preset
    assert "best verified" in helps["train"] and "+experiment=paper" in helps["train"]
    assert "- recipe: " in helps["train"] and "- paper: " in helps["train"]
    assert "exploration=gains flow.layers=0" not in helps["train"]
    assert "RESULTS/README.md" not in helps["study"]


def test_defaults_are_shown_from_conf_with_units(helps: dict[str, str]) -> None:
    pm, play = load_defaults("pointmass"), load_defaults("play")
    text = helps["demo pointmass"]
    assert f"[default: ({pm['n']} in conf/pointmass.yaml)]" in text
    assert f"[default: ({pm['steps']} in conf/pointmass.yaml)]" in text
    assert "Mass of every agent [kg]" in text and f"({pm['mass']} kg in" in text
    assert f"[default: ({play['episodes']} in conf/play.yaml)]" in helps["play"]
    assert "offsets=[0.05,0.1]` (start offsets ±z in m)" in helps["eval-offsets"]


def test_loading_runs_is_said_not_to_unpickle_unless_trusted(helps: dict[str, str]) -> None:
    for name in ("play", "eval-offsets", "train"):
        text = " ".join(helps[name].split())
        assert "without unpickling" in text and "trust=true" in text, name


def test_train_help_lists_every_group_and_preset_in_one_line_with_its_docs(
    helps: dict[str, str],
) -> None:
    from cnfctl.cli_help import GROUPS, group_line
    from cnfctl.config import default_choices, presets

    text = helps["train"]
    for group, chosen in default_choices("train").items():
        assert group in GROUPS, group  # every group says what it sets and where it is documented
        assert group_line(group, chosen) in text, group
        assert GROUPS[group][1].startswith("docs/") and GROUPS[group][1] in text
    for name, about in presets().items():
        assert f"- {name}: {about}" in text, name
    assert "conf/GROUP/OPTION.yaml" in text


def test_ui_help_is_true_and_the_port_has_one_way(helps: dict[str, str], tmp_path) -> None:
    """Start-up takes about 5 s (measured; not ~20 s), the port is `port=N` only: `--port` is
    not offered and is a one-line error naming `port=N`."""
    text = helps["ui"]
    assert "about 5 s" in text and "20 s" not in text
    assert "port=N" in text and "--port" not in text
    proc = run_command([CNFCTL, "ui", "--port", "5055"], tmp_path, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr == "error: give the port as port=5055 (conf/ui.yaml), not --port\n"
    assert not (tmp_path / "mlflow.db").exists() and not proc.stdout

"""Presets (conf/experiment/, docs/learning.md "Presets and defaults"): every preset composes and
validates; the default of each policy is a preset whose committed study entry meets its targets
(read from the committed files); a preset typo is one line; a run records its preset."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import CNFCTL, TINY, cli_env, run_command
from omegaconf import OmegaConf

from cnfctl.config import (
    CONF_DIR,
    PRESET_GROUP,
    ConfigError,
    compose,
    default_preset,
    group_options,
    presets,
)
from cnfctl.config_diff import comparable
from cnfctl.experiments.study import study
from cnfctl.experiments.study.summary import offsets_counts
from cnfctl.schema import parse

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

REPO = Path(__file__).resolve().parent.parent
POLICIES = ("cnf_ti", "cnf_n", "nn")


def resolved(overrides: list[str]) -> dict:
    cfg = OmegaConf.to_container(compose("train", overrides), resolve=True)
    assert isinstance(cfg, dict)
    return cfg


def plan_entries() -> list:
    return [
        e for name in study.PLANS for e in study.entries(study.load_config([f"plan={name}"])[0])
    ]


def test_every_preset_has_a_two_line_header_and_composes_and_validates() -> None:
    used = {(e.preset, e.policy) for e in plan_entries()}
    for name in group_options(PRESET_GROUP):
        lines = (CONF_DIR / PRESET_GROUP / f"{name}.yaml").read_text().splitlines()
        assert lines[0] == "# @package _global_", name
        assert lines[1].startswith("# ") and lines[2].startswith("# Results: "), name
        ok = []
        for policy in POLICIES:
            cfg = resolved([f"+experiment={name}", f"policy={policy}"])
            assert cfg["group"][PRESET_GROUP] == name
            try:
                parse(cfg)
            except ConfigError:
                assert (name, policy) not in used, f"{name} with policy={policy} is planned"
                continue
            ok.append(policy)
        assert ok, f"preset {name} validates with no policy"


def test_every_results_path_a_preset_names_is_committed() -> None:
    for name in group_options(PRESET_GROUP):
        header = (CONF_DIR / PRESET_GROUP / f"{name}.yaml").read_text().splitlines()[2]
        paths = [w.rstrip(".,;)") for w in header.split() if w.startswith("results/")]
        for path in paths:
            assert (REPO / path).exists(), f"conf/experiment/{name}.yaml names {path}"


def _committed(entry: str) -> list[dict]:
    finals = sorted((REPO / "results" / "runs" / entry).glob("seed*/final.json"))
    return [json.loads(p.read_text()) for p in finals]


@pytest.mark.parametrize("policy", POLICIES)
def test_the_default_of_each_policy_is_a_planned_preset_that_meets_its_targets(policy) -> None:
    name = default_preset("train", [f"policy={policy}"])
    assert name in group_options(PRESET_GROUP)
    assert comparable(resolved([f"policy={policy}"])) == comparable(
        resolved([f"+experiment={name}", f"policy={policy}"])
    )
    cfg, _ = study.load_config([])  # the main plan holds the defaults' entries
    (entry,) = [e for e in study.entries(cfg) if (e.preset, e.policy) == (name, policy)]
    finals = _committed(entry.name)
    assert len(finals) == len(entry.seeds) == 10, f"{entry.name}: not every seed is committed"
    targets = study.expanded_targets(cfg["targets"], [entry.name])
    thr = targets["threshold"]
    for goal in targets["seeds_above"]:
        above = sum(f["eval_success_rate"] >= thr for f in finals)
        assert above >= goal["at_least"], (entry.name, above, goal)
    for goal in targets["offsets"]:
        ok, _, _ = offsets_counts(REPO / "results" / "offsets" / "table.csv", entry.name)
        assert ok >= goal["at_least"], (entry.name, ok, goal)
    if policy == "cnf_ti":  # the recipe: every seed, Table I best >= 55 of 60
        assert targets["seeds_above"] and targets["offsets"], "CNF-TI's default has no targets"


def test_a_learner_or_a_tuned_setting_on_the_command_line_means_no_default_preset() -> None:
    assert default_preset("train", ["policy=cnf_ti", "algo=ppo"]) is None
    assert default_preset("train", ["tuned=cnf_ti"]) is None
    paper = resolved(["+experiment=paper"])
    assert comparable(resolved(["algo=ppo"]), ["group.experiment"]) == comparable(
        paper, ["group.experiment"]
    )
    assert paper["algo"]["name"] == "ppo" and resolved([])["algo"]["name"] == "ars"


def test_the_train_help_lists_every_preset_in_one_line() -> None:
    about = presets()
    assert set(about) == set(group_options(PRESET_GROUP))
    assert all(text and "\n" not in text for text in about.values())


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["+experiment=recipee"], "unknown preset 'recipee' — did you mean 'recipe'?"),
        (["+experiment=paper", "+experiment=recipe"], "one preset at a time"),
    ],
)
def test_a_preset_typo_is_one_line_and_leaves_no_run(tmp_path: Path, args, needle) -> None:
    proc = run_command(
        [CNFCTL, "train", *args, "train.progress=false"], tmp_path, cli_env(tmp_path), 120
    )
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and needle in lines[0], proc.stderr
    assert not (tmp_path / "runs" / "train").exists()


def test_a_run_prints_and_records_its_preset(tmp_path: Path) -> None:
    args = ["train", "+experiment=paper", *TINY, "train.epochs=1", "experiment=p"]
    proc = run_command([CNFCTL, *args], tmp_path, cli_env(tmp_path), 300)
    assert proc.returncode == 0, proc.stderr
    first = proc.stderr.splitlines()[0]
    assert first.startswith("train: cnf_ti: preset paper (The paper's setting"), first
    (folder,) = (tmp_path / "runs" / "train" / "p").glob("*/config.yaml")
    saved = OmegaConf.load(folder)
    assert saved.group.experiment == "paper" and saved.algo.name == "ppo"
    from mlflow.tracking import MlflowClient

    run = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").get_run(folder.parent.name)
    assert run.data.tags["preset"] == "paper"
    assert run.data.params["group.experiment"] == "paper"

"""`cnfctl study`: a tiny study through the real entry point — tree, README, skip on
rerun, resume of an interrupted run — bad input, and the committed results/README.md."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import CNFCTL, QUICK_END, cli_env, run_command

from cnfctl.config import ConfigError
from cnfctl.experiments.study import readme as study_readme
from cnfctl.experiments.study import study
from cnfctl.learners.heldout import wilson

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

REPO = Path(__file__).resolve().parent.parent
NAMES = ("cnf_ti", "linear")
TINY = [
    "only=[cnf_ti,linear]",
    "seeds=0..1",
    "entries.linear.seeds=0..1",
    "train.epochs=2",
    "train.checkpoint_every=1",
    "train.episodes_per_epoch=2",
    "train.n_envs=2",
    "env.horizon=20",
    "train.eval_episodes=2",
    "train.progress=false",
    *QUICK_END,
    "offsets=['trials=1','offsets=[0.05]']",
]


def run(tmp: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return run_command([CNFCTL, "study", *args], tmp, cli_env(tmp), timeout)


def finals(results: Path) -> dict[str, float]:
    """``name/seedk`` -> mtime of its exported final.json."""
    return {
        f"{p.parent.parent.name}/{p.parent.name}": p.stat().st_mtime
        for p in (results / "runs").glob("*/seed*/final.json")
    }


#: The tests of the tiny study's tree: one worker runs them all, so the study is run once
#: (`make test`: --dist loadgroup).
ON_TREE = pytest.mark.xdist_group("study_tree")


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    """One tiny study (2 entries x 2 seeds; serial: spawning workers costs more than the runs)."""
    tmp = tmp_path_factory.mktemp("study")
    proc = run(tmp, "results=results", "launcher=serial", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp, proc


@ON_TREE
def test_study_writes_the_results_tree_and_readme(tree) -> None:
    tmp, proc = tree
    results = tmp / "results"
    for name in NAMES:
        for seed in (0, 1):
            folder = results / "runs" / name / f"seed{seed}"
            for f in ("config.yaml", "metrics.csv", "final.json", "model.zip"):
                assert (folder / f).is_file(), folder / f
            with (folder / "metrics.csv").open() as fh:
                rows = list(csv.DictReader(fh))
            assert len(rows) == 2  # one row per epoch
            assert {"epoch", "env_steps", "return_mean", "success_rate"} <= set(rows[0])
            final = json.loads((folder / "final.json").read_text())
            assert final["policy"] == name and final["seed"] == seed
            assert final["env_steps"] == 80
            # 2 evaluation episodes at the end: a rate of k/2, the last row's evaluation
            assert final["eval_success_rate"] == float(rows[-1]["eval_success_rate"])
            assert final["eval_success_rate"] in (0.0, 0.5, 1.0)
            assert final["heldout_episodes"] == 2 and final["heldout_success_rate"] in (0, 0.5, 1)
    linear = (results / "runs/linear/seed0/config.yaml").read_text()
    assert "layers: 0" in linear and "kind: cnf_ti" in linear
    table = (results / "offsets" / "table.md").read_text()
    assert "| cnf_ti |" in table and "| linear |" in table
    # the reference controllers' rows (references of conf/study.yaml), only in the best-run table
    assert "| scripted | reference | +z |" in table and "| linear_best | reference | -z |" in table
    assert "| scripted |" not in (results / "offsets_pooled" / "table.md").read_text()
    pooled = (results / "offsets_pooled" / "table.md").read_text()
    assert "| cnf_ti | 2 runs | +z | " in pooled and "/2 [" in pooled  # 2 runs x 1 trial
    text = (results / "README.md").read_text()
    assert (results / "learning_curves.png").stat().st_size > 10_000
    for part in (
        "- **The paper's setting (PPO)** — final success ≥ 90% on CNF-TI 0 of 2 finished",
        "## Every entry against its targets",
        "| the paper's setting (PPO) | CNF-TI | `cnf_ti` | 0 of 2 finished (≥ 8 of 10: open) |",
        "planned runs finished**; not yet: `cnf_ti` seeds 2–9",
        "seed 1",
        "## Learning curves (Fig. 6)",
        "## Table I: generalization to untrained offsets",
        "| setting | policy | +0.05 | −0.05 | total |",
        "| the paper's setting (PPO) | linear consensus | ",
        "| reference | scripted inserter | ",
        "## Held-out starts",
        "## Ablations",
        "| linear | linear consensus (PPO) | 2 | ",
        "\ncnfctl study --report-only\n",
        "command line): `train.epochs=2 train.checkpoint_every=1",
    ):
        assert part in text, part
    # lockstep order: seed 0 of every entry before seed 1
    order = [ln.split()[0] for ln in proc.stdout.splitlines() if "/seed" in ln]
    assert order == ["cnf_ti/seed0", "linear/seed0", "cnf_ti/seed1", "linear/seed1"]


@ON_TREE
def test_rerun_skips_everything_and_regenerates_the_same_readme(tree) -> None:
    tmp, _ = tree
    results = tmp / "results"
    before, readme = finals(results), (results / "README.md").read_bytes()
    proc = run(tmp, "results=results", "launcher=serial", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("done (exported)") == 4
    assert "training" not in proc.stderr and "eval-offsets on" not in proc.stderr
    assert finals(results) == before
    assert (results / "README.md").read_bytes() == readme
    # --report-only writes the same README from results/ and the plan alone, wherever asked to
    out = tmp / "elsewhere"
    plan = ["plan=main", "results=results", "entries.linear.seeds=0..1"]
    proc = run(tmp, "--report-only", *plan, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert (out / "README.md").read_bytes() == readme
    # without plan=: every plan's page (the levers' entries: none exported here)
    proc = run(tmp, "--report-only", "results=results", "--out", str(tmp / "all"))
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp / "all").glob("*.md")) == ["LEVERS.md", "README.md"]


@ON_TREE
def test_an_interrupted_run_is_resumed_into_the_same_run(tree) -> None:
    tmp, _ = tree
    results = tmp / "results"
    rid = json.loads((results / "runs/cnf_ti/seed1/final.json").read_text())["run_id"]
    folder = tmp / "runs/train/study" / rid
    # as if killed after epoch 1: a checkpoint, no final.json, not exported
    shutil.rmtree(results / "runs/cnf_ti/seed1")
    shutil.rmtree(folder / "checkpoints/epoch_0002")
    (folder / "final.json").unlink()
    (folder / "model.zip").unlink()
    # and started by an older cnfctl: the config keys added since are missing from its folder
    import yaml

    saved = yaml.safe_load((folder / "config.yaml").read_text())
    for key in ("sde_features", "sde_feature_scale", "sde_white_std", "policy_warmup_epochs"):
        del saved["algo"][key]
    (folder / "config.yaml").write_text(yaml.safe_dump(saved))
    before = finals(results)
    proc = run(tmp, "results=results", "launcher=serial", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"cnf_ti/seed1         resume {rid} from epoch 1" in proc.stdout
    assert "training 1 run(s)" in proc.stderr
    final = json.loads((results / "runs/cnf_ti/seed1/final.json").read_text())
    assert final["run_id"] == rid and final["epochs"] == 2
    assert "# resumed: cnfctl study" in (folder / "command.txt").read_text()
    after = finals(results)
    assert {k: v for k, v in after.items() if k != "cnf_ti/seed1"} == before  # others untouched
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp}/mlflow.db")
    assert client.get_run(rid).info.status == "FINISHED"
    record = json.loads((results / "study.json").read_text())
    assert [s["runs"] for s in record["sittings"]][-1] == ["cnf_ti/seed1"]
    # `seeds=0..1` trained a subset in these sittings: the plan is still conf/study.yaml's
    plan = {p["name"]: p["seeds"] for p in record["entries"]}
    assert plan["cnf_ti"] == list(range(10)) and plan["linear"] == [0, 1]


@ON_TREE
def test_an_exported_run_of_another_config_is_a_one_line_error(tree) -> None:
    tmp, _ = tree
    proc = run(tmp, "results=results", "--dry-run", *TINY, "algo.ent_coef=0.01")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "another config (algo.ent_coef" in proc.stderr


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("entries.cnf_ti.policy=bogus", "entries.cnf_ti.policy='bogus' is unknown"),
        ("entries.cnf_ti.preset=recipee", "entries.cnf_ti.preset='recipee' is unknown"),
        ("entries.cnf_ti.preset=recipee", "did you mean 'recipe'?"),
        (
            "+entries.cnf_ti.overrides=['a=1','b=2','c=3']",
            "has 3 items, at most 2: name the setting",
        ),
        ("plan=lever", "plan='lever' is unknown — did you mean 'levers'?"),
        ("seeds=[]", "seeds=[] must be non-empty"),
        ("entries.linear.seeds=3..1", "is empty"),
        ("only=[cnf_tii]", "unknown entry cnf_tii"),
        ("seed=3", "the study sets seed itself"),
        ("algo.learning_rate=1e-4,3e-4", "is a sweep"),
        ("extra=['policy=nn']", "the study sets policy itself"),
        ("launcher.jobs=0", "launcher.jobs=0 must be a positive integer"),
        ("+groups.0.entries.cnf_tii=null", "groups[0]: unknown or repeated entry 'cnf_tii'"),
        ("+groups.1.entries.cnf_ti=null", "groups[1]: unknown or repeated entry 'cnf_ti'"),
        ("+groups.0.colour=red", "groups[0] must be {title: TEXT"),
    ],
)
def test_bad_study_config_is_a_config_error(override: str, message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        study.load_config([override])
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_bad_input_through_the_cli_is_one_line_and_exit_2(tmp_path: Path) -> None:
    proc = run(tmp_path, "--dry-run", "entries.nn.policy=mlp")
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: entries.nn.policy='mlp' is unknown")
    assert proc.stderr.count("\n") == 1
    assert not (tmp_path / "results").exists()


def test_committed_pages_are_what_report_only_writes(tmp_path: Path, monkeypatch) -> None:
    """Every plan's committed page and record are what `cnfctl study --report-only` writes from
    conf/ and the committed files."""
    results = REPO / "results"
    if not (results / "runs").is_dir():
        pytest.skip("results/runs/ does not exist yet: the study has not been run and committed")
    monkeypatch.chdir(REPO)  # the pages name results/ as the command line does: relative
    for written in study.report_only([], tmp_path):
        committed = results / written.name
        assert committed.is_file(), f"{committed.name} is missing"
        assert written.read_bytes() == committed.read_bytes(), (
            f"results/{committed.name} is stale: run `cnfctl study --report-only` and commit it"
        )
    for name in study.PLANS:
        cfg, _ = study.load_config([f"plan={name}"])
        have = json.loads((results / cfg["record"]).read_text())
        want = study.plan_record(cfg)
        assert have == json.loads(json.dumps(want)), f"results/{cfg['record']} is stale"


def _section(text: str, heading: str) -> list[str]:
    """The lines of a Markdown section, from its heading to the next of the same level."""
    lines = text.splitlines()
    start = lines.index(heading)
    level = heading.split(" ")[0] + " "
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith(level)), len(lines))
    return lines[start:end]


def test_the_pages_open_with_what_holds() -> None:
    """results/README.md: at most 300 lines, its entry × target table within the first 60 and
    every entry of the page's headline groups in it; README.md's results: at most 50 lines, its
    numbers the page's own (the generated block, checked against the committed files)."""
    page = (REPO / "results" / "README.md").read_text().splitlines()
    assert len(page) <= 300
    first = next(i for i, ln in enumerate(page) if ln.startswith("| "))
    assert first < 60 and page[first].startswith("| setting | policy | entry |")
    cfg, _ = study.load_config([])
    headline = [g for g in cfg["groups"] if g.get("headline")]
    assert [ln for ln in page[:first] if ln.startswith("- **")] == [
        ln for ln in page[:first] if ln.startswith("- ")
    ] and len([ln for ln in page[:first] if ln.startswith("- **")]) == len(headline) == 3
    table = page[first : first + 2 + sum(len(g["entries"]) for g in cfg["groups"])]
    for group in headline:
        for name in group["entries"]:
            assert any(f"| `{name}` |" in ln for ln in table), name
    readme = (REPO / "README.md").read_text()
    section = _section(readme, "## Results so far")
    assert len(section) <= 50
    block = study_readme.summary_block(REPO / "results")
    assert block in readme, "README.md's results are stale: run `cnfctl study --report-only`"
    assert all(ln in section for ln in block.splitlines())
    for name in ("HISTORY.md", "LEVERS.md", "levers/README.md"):
        assert (REPO / "results" / name).is_file() and f"results/{name}" in "\n".join(section)


def test_every_committed_run_is_named_by_a_plan() -> None:
    """No run folder of results/runs/ falls out of the plans: each is an entry x seed of one."""
    named = {
        (e.name, s)
        for name in study.PLANS
        for e in study.entries(study.load_config([f"plan={name}"])[0])
        for s in e.seeds
    }
    committed = {
        (p.parent.parent.name, int(p.parent.name.removeprefix("seed")))
        for p in (REPO / "results" / "runs").glob("*/seed*/final.json")
    }
    assert not committed - named, f"runs no plan names: {sorted(committed - named)}"
    names = [
        e.name
        for name in study.PLANS
        for e in study.entries(study.load_config([f"plan={name}"])[0])
    ]
    assert len(names) == len(set(names)), "an entry name is in two plans"


TARGETS = {
    "threshold": 0.9,
    "seeds_above": [
        {"policy": "cnf_ti", "at_least": 8, "of": 10},
        {"policy": "cnf_n", "at_least": 8, "of": 10},
    ],
    "steps_to_threshold": [{"policy": "cnf_ti", "at_most": 500000}],
    "offsets": [{"policy": "cnf_ti", "at_least": 55}],
    "offsets_pooled": [{"policy": "cnf_ti", "at_least": 0.85}],
    "heldout_mean": [
        {"policy": "cnf_ti", "at_least": 0.9},
        {"policy": "cnf_n", "at_least": 0.9},
    ],
}


def fake_results(root: Path, runs: dict[str, list[list[float]]]) -> None:
    """A results tree: ``runs[name][seed]`` = eval success per epoch (final eval = last)."""
    import yaml

    for name, seeds in runs.items():
        for seed, success in enumerate(seeds):
            folder = root / "runs" / name / f"seed{seed}"
            folder.mkdir(parents=True)
            rows = ["epoch,env_steps,return_mean,success_rate,eval_success_rate,eval_return"]
            rows += [
                f"{i + 1},{(i + 1) * 5000},{-40 + 10 * s},{s},{s},{-40 + 10 * s}"
                for i, s in enumerate(success)
            ]
            (folder / "metrics.csv").write_text("\n".join(rows) + "\n")
            (folder / "config.yaml").write_text(yaml.safe_dump({"seed": seed}))
            final = {
                "run_id": f"{name}{seed}",
                "policy": name,
                "seed": seed,
                "eval_success_rate": success[-1],
                "eval_return": -1.0,
                "env_steps": 5000 * len(success),
                "wall_clock_s": 7200.0,
                "env_steps_per_s": 500.0,
            }
            if name == "cnf_ti":  # held-out: 95 of 100 on seeds 0-4, 80 of 100 on the others
                rate = 0.95 if seed < 5 else 0.8
                ci = [round(v, 4) for v in wilson(round(100 * rate), 100)]
                final.update(heldout_success_rate=rate, heldout_episodes=100, heldout_ci95=ci)
            (folder / "final.json").write_text(json.dumps(final))
    cfg = {
        "experiment": "study",
        "extra": [],
        "results": "results",
        "offsets": [],
        "targets": TARGETS,
        "policies": [
            {"name": n, "policy": n, "seeds": list(range(10)), "overrides": []} for n in runs
        ],
        "sittings": [{"command": "cnfctl study", "commit": "abc", "machine": "m", "runs": []}],
    }
    (root / "study.json").write_text(json.dumps(cfg))
    (root / "offsets").mkdir()
    header = "policy,run,direction,0.05,0.10"
    lines = [header, "cnf_ti,cnf_ti0,1,5/5,n/a", "cnf_ti,cnf_ti0,-1,4/5,5/5"]
    (root / "offsets" / "table.csv").write_text("\n".join(lines) + "\n")
    (root / "offsets" / "table.md").write_text("# Table\n\n| policy |\n| --- |\n| cnf_ti |\n")


def _row(text: str, entry: str) -> list[str]:
    """The cells of ``entry``'s row of the page's entry × target table."""
    (line,) = [ln for ln in text.splitlines() if f"| `{entry}` |" in ln]
    return [c.strip() for c in line.strip("|").split(" | ")]


def test_targets_are_computed_from_the_data(tmp_path: Path) -> None:
    good = [0.5, 0.95, 0.95]  # reaches 90 % at 10000 env steps, final 0.95
    fake_results(
        tmp_path,
        {"cnf_ti": [good] * 9 + [[0.0, 0.0, 0.5]], "cnf_n": [good, good, [0.0, 0.2, 0.3]]},
    )
    text = study_readme.readme_text(tmp_path)
    lo, hi = wilson(875, 1000)
    # held-out: mean 0.875 of the 10 cnf_ti runs < 0.90; Table I: 14 of 15 < 55, pooled absent
    assert _row(text, "cnf_ti")[3:] == [
        "9 of 10 (≥ 8 of 10: **met**)",
        "0.875 (≥ 90%: **missed**)",
        "1e+04 (≤ 5e+05: **met**)",
        "14 of 15 (≥ 55: **missed**)",
        "—",
    ]
    # cnf_n: 2 of 3 above, 7 seeds to go: not decided yet; no held-out evaluation
    assert _row(text, "cnf_n")[3:6] == ["2 of 3 finished (≥ 8 of 10: open)", "—", "1e+04"]
    assert (
        "- **Entries** — final success ≥ 90% on cnf_ti 9 of 10, cnf_n 2 of 3 finished seeds; "
        "targets: 2 met, 2 missed, 1 open." in text
    )
    assert "**13 of 20 planned runs finished**; not yet: `cnf_n` seeds 3–9" in text
    assert f"| cnf_ti | 10 | 0.875 | 0.80 – 0.95 | 875/1000 [{lo:.3f}, {hi:.3f}] |" in text
    assert "- trained at commit(s): `abc`" in text
    fake_results(tmp_path / "b", {"cnf_ti": [good] * 10, "cnf_n": [[0.0]] * 3})
    text = study_readme.readme_text(tmp_path / "b")
    assert _row(text, "cnf_n")[3] == "0 of 3 finished (≥ 8 of 10: **missed**)"  # 0 + 7 < 8


def test_the_top_readme_s_results_are_rewritten_between_their_markers_only(
    tmp_path: Path, monkeypatch
) -> None:
    """write_summary replaces what is between the markers and nothing else; a README.md
    without them (any other folder's) is left alone."""
    fake_results(tmp_path / "results", {"cnf_ti": [[0.5, 0.95, 0.95]] * 2})
    monkeypatch.chdir(tmp_path)
    assert study.write_summary(Path("results"), study_readme.read_record(Path("results"))) is None
    (tmp_path / "README.md").write_text("# Mine\n")
    assert study.write_summary(Path("results"), {}) is None
    assert (tmp_path / "README.md").read_text() == "# Mine\n"
    begin, end = study_readme.SUMMARY_BEGIN, study_readme.SUMMARY_END
    (tmp_path / "README.md").write_text(f"# Mine\n\nbefore\n{begin}\nstale\n{end}\nafter\n")
    record = study_readme.read_record(Path("results"))
    assert study.write_summary(Path("results"), record) == Path("README.md")
    text = (tmp_path / "README.md").read_text()
    assert text.startswith("# Mine\n\nbefore\n") and text.endswith("\nafter\n")
    assert "stale" not in text and "| `cnf_ti` | 2 of 2 finished" in text

"""The `cnfctl` command line: thin Typer commands over the library functions.

Each command turns its options into Hydra overrides, composes `conf/`, and calls one function.
Mistakes (:class:`cnfctl.errors.ConfigError`) become a one-line ``error: …`` and exit code 2.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from cnfctl.cli_help import conf_option, plain_help, train_epilog, unwrap
from cnfctl.errors import ConfigError
from cnfctl.outputs import TABLE_MD

F = TypeVar("F", bound=Callable[..., Any])
plain_help()


app = typer.Typer(
    help=(
        "Consensus-based normalizing-flow (CNF) control: point-mass demos, the dual-arm "
        "peg-in-hole environment, training of CNF-N, CNF-TI and NN policies with PPO "
        "(algo=ppo, the paper's learner), ARS (algo=ars, the best verified setting that "
        "`cnfctl train` trains by default) or CMA-ES (algo=cma), hyperparameter studies, "
        "evaluation (Table I) and reports (docs/learning.md).\n\n"
        "Every command takes Hydra-style KEY=VALUE overrides of the configs in conf/."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
demo_app = typer.Typer(
    help="Demos: point-mass consensus (paper Figs. 4-5) and dual-arm rollouts.",
    no_args_is_help=True,
)
app.add_typer(demo_app, name="demo")

Overrides = Annotated[
    list[str] | None, typer.Argument(help="KEY=VALUE overrides of the config (see conf/).")
]


def fail(message: str, code: int = 2) -> None:
    """Print a one-line error and exit (no traceback)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def friendly(fn: F) -> F:
    """Turn configuration mistakes into one-line errors and Ctrl-C into exit code 130 (and
    unwrap the help text: :func:`unwrap`)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ConfigError as exc:
            fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None

    wrapper.__doc__ = unwrap(fn.__doc__)
    return wrapper  # type: ignore[return-value]


def split_overrides(args: list[str]) -> tuple[list[str], list[str]]:
    """``(KEY=VALUE overrides, other arguments)`` of a command's positional arguments.

    >>> split_overrides(["runs/x", "tracking.uri=sqlite:///a.db", "+k=1"])
    (['tracking.uri=sqlite:///a.db', '+k=1'], ['runs/x'])
    """
    import re

    is_override = re.compile(r"^[+~]?[A-Za-z_][\w.@/-]*=").match
    return [a for a in args if is_override(a)], [a for a in args if not is_override(a)]


def option_overrides(**options: Any) -> list[str]:
    """The CLI options that were given (not None), as Hydra overrides."""
    out = []
    for key, value in options.items():
        if value is None:
            continue
        if isinstance(value, bool):
            value = str(value).lower()
        elif isinstance(value, Path):
            value = str(value)
        out.append(f"{key}={value}")
    return out


#: The configs whose keys some options set (their defaults are shown from there).
PM, DUALARM, PLAY = "pointmass", "dualarm", "play"


@demo_app.command("pointmass")
@friendly
def demo_pointmass(
    overrides: Overrides = None,
    n: Annotated[int | None, conf_option(PM, "n")] = None,
    controller: Annotated[str | None, conf_option(PM, "controller")] = None,
    graph: Annotated[str | None, conf_option(PM, "graph")] = None,
    layers: Annotated[int | None, conf_option(PM, "layers")] = None,
    instances: Annotated[int | None, conf_option(PM, "instances")] = None,
    mass: Annotated[float | None, conf_option(PM, "mass")] = None,
    steps: Annotated[int | None, conf_option(PM, "steps")] = None,
    dt: Annotated[float | None, conf_option(PM, "dt")] = None,
    seed: Annotated[int | None, conf_option(PM, "seed")] = None,
    translate: Annotated[
        bool | None,
        conf_option(PM, "translate", "--translate/--no-translate"),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default: new folder in runs/demo/).")
    ] = None,
) -> None:
    """Simulate point masses under a CNF controller: a figure, trajectories.npz, an MLflow run.

    Fig. 4: `--n 4`. Fig. 5a: `--n 2 --controller cnf_ti --layers 6 --mass 0.5`;
    Fig. 5b: add `--translate`.
    Defaults are in conf/pointmass.yaml.
    """
    from cnfctl.config import compose
    from cnfctl.experiments.demos.pointmass_demo import run_demo

    opts = option_overrides(
        n=n,
        controller=controller,
        graph=graph,
        layers=layers,
        instances=instances,
        mass=mass,
        steps=steps,
        dt=dt,
        seed=seed,
        translate=translate,
        out=out,
    )
    cfg = compose("pointmass", [*(overrides or []), *opts])
    result = run_demo(cfg)
    typer.echo(f"figure:       {result.figure}")
    typer.echo(f"trajectories: {result.trajectories}")
    typer.echo(f"final consensus error (max pairwise distance): {result.final_error:.3g}")
    typer.echo(f"mlflow run:   {result.run_id} ({cfg.tracking.uri}; cnfctl ui shows it)")


# --- commands of the environment, training and analysis are registered below -----------------


@demo_app.command("dualarm")
@friendly
def demo_dualarm(
    overrides: Overrides = None,
    controller: Annotated[
        str | None,
        conf_option(DUALARM, "demo_controller"),
    ] = None,
    episodes: Annotated[int | None, conf_option(DUALARM, "episodes")] = None,
    seed: Annotated[int | None, conf_option(DUALARM, "seed")] = None,
    offset: Annotated[
        float | None,
        conf_option("env/dual_arm", "offset"),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default: runs/demo/...).")
    ] = None,
) -> None:
    """Roll out a hand-written controller on the dual-arm peg-in-hole task; write a GIF.

    Writes dualarm.gif, distances.csv (per episode and step) and config.yaml. Defaults are in
    conf/dualarm.yaml and conf/env/dual_arm.yaml (e.g. `env.horizon=300`, `mlflow=true`).
    """
    from cnfctl.config import compose
    from cnfctl.experiments.demos.dualarm_demo import run_demo

    opts = option_overrides(demo_controller=controller, episodes=episodes, seed=seed, out=out)
    if offset is not None:
        opts.append(f"env.offset={offset}")
    result = run_demo(compose("dualarm", [*(overrides or []), *opts]))
    for i, dist in enumerate(result.final_distances):
        typer.echo(f"episode {i}: final distance {dist * 100:.2f} cm")
    typer.echo(f"success: {result.successes}/{result.episodes}")
    typer.echo(f"gif:       {result.gif}")
    typer.echo(f"distances: {result.distances}")
    typer.echo(f"mlflow run: {result.run_id}")


@app.command("train")
@friendly
def train(
    overrides: Overrides = None,
    resume: Annotated[
        str | None,
        typer.Option(
            "--resume",
            metavar="RUN_ID",
            help="Continue a run (or every unfinished run of a sweep's parent run) from "
            "its last checkpoint, into the same MLflow run.",
        ),
    ] = None,
) -> None:
    """Train a CNF-TI, CNF-N or NN policy on the dual-arm peg-in-hole task (docs/learning.md).

    `cnfctl train policy=cnf_ti seed=0..9` trains each policy's best verified setting: the
    preset that `presets` of conf/train.yaml names for it (results/README.md). `+experiment=paper`
    trains the paper's setting (PPO, the published hyperparameters), `+experiment=NAME` any preset
    below, `algo=ppo`, `algo=ars` or `algo=cma` a learner at its defaults (conf/algo/).

    Sweeps: `seed=0..9` (inclusive range), `policy=cnf_n,cnf_ti,nn` (comma list), cross products.
    One MLflow parent run per invocation, one child run per configuration. Parallel:
    `launcher=local launcher.jobs=2`, or `launcher=slurm launcher.partition=NAME`.

    --resume loads the run's last checkpoint without unpickling it (model.zip rebuilt from the
    run's config and its tensors, rng.json); one only unpickling could load (rng.pkl of an
    older cnfctl) is refused unless `--resume RUN_ID trust=true` (README, "Runs from others").
    """
    from cnfctl.experiments.launch.summary import summary_table
    from cnfctl.experiments.launch.sweep import resume as resume_runs
    from cnfctl.experiments.launch.sweep import run_sweep

    sweep = resume_runs(resume, overrides or []) if resume else run_sweep(overrides or [])
    typer.echo(summary_table(sweep.results), nl=False)
    typer.echo(f"parent run: {sweep.parent_run_id}")
    if sweep.exit_code:
        raise typer.Exit(sweep.exit_code)


train.__doc__ = f"{train.__doc__}\n\n{train_epilog()}"


@app.command("tune")
@friendly
def tune(overrides: Overrides = None) -> None:
    """Optuna study (TPE, median pruner) of short training runs over a search space.

    Learners: PPO (the default; space conf/tune/<policy>.yaml) or ARS (`algo=ars`; space
    conf/tune/ars_<policy>.yaml); CMA-ES (`algo=cma`) has no search space in conf/tune/.

    `cnfctl tune policy=nn tune.trials=24 tune.budget=100000 launcher=local launcher.jobs=2`.
    A rerun continues the study (runs/tune/optuna.db). The best settings go to
    conf/tuned/<study>.yaml: `cnfctl train tuned=cnf_ti`. Defaults are in conf/tune.yaml.
    """
    from cnfctl.experiments.tune.report import how_to_use
    from cnfctl.experiments.tune.tune import run_tune

    result = run_tune(overrides or [])
    typer.echo(result.summary, nl=False)
    typer.echo(f"summary: {result.out / 'summary.md'}")
    if result.tuned is not None:
        typer.echo(f"tuned config: {result.tuned} (use: {how_to_use(result.tuned)})")
    typer.echo(f"parent run: {result.parent_run_id}")
    if result.stopped:  # by a signal: 128 + its number (SIGTERM 143, Ctrl-C 130), as train's
        from cnfctl.learners.stop import STOP

        raise typer.Exit(128 + STOP.signum if STOP.signum else 1)


def _report_args(
    args: list[str], experiment: str | None, notes: Path | None, offsets_table: Path | None
) -> tuple[list[str], Path | None]:
    """``report``'s arguments checked: (its KEY=VALUE overrides, its RUNS folder or None)."""
    overrides, folders = split_overrides(args)
    if len(folders) > 1:
        raise ConfigError(f"give one RUNS folder, got {len(folders)}: {' '.join(folders)}")
    runs = Path(folders[0]) if folders else None
    if runs is not None and experiment is not None:
        raise ConfigError("give a RUNS folder or --experiment NAME, not both")
    if notes is not None and not notes.is_file():
        raise ConfigError(f"--notes {notes}: no such file")
    if offsets_table is not None and not offsets_table.is_file():
        raise ConfigError(f"--offsets-table {offsets_table}: no such file")
    return overrides, runs


@app.command("report")
@friendly
def report(
    args: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="RUNS|KEY=VALUE",
            help="RUNS: a folder holding finished run folders (searched recursively; default "
            "results/runs, or use --experiment). KEY=VALUE: overrides of conf/report.yaml "
            "(tracking.uri=...).",
        ),
    ] = None,
    experiment: Annotated[
        str | None,
        typer.Option(
            help="Report the FINISHED training runs of this MLflow experiment (in tracking.uri: "
            "conf/tracking/default.yaml, MLFLOW_TRACKING_URI or tracking.uri=...) instead of a "
            "folder."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Where to write the report (default: runs/reports/NAME).")
    ] = None,
    export: Annotated[
        Path | None,
        typer.Option(
            help="First copy each run's small files to EXPORT/<policy>/seed<k>/ and "
            "report from there (for committing results)."
        ),
    ] = None,
    title: Annotated[str | None, typer.Option(help="Report title.")] = None,
    notes: Annotated[
        Path | None, typer.Option(help="A Markdown file whose text goes under the title.")
    ] = None,
    offsets_table: Annotated[
        Path | None,
        typer.Option(
            help="The eval-offsets table.md to include as Table I (default: offsets/table.md "
            "beside RUNS, as `cnfctl study` writes it, else the newest "
            "runs/eval_offsets/*/table.md, if any)."
        ),
    ] = None,
    log: Annotated[
        bool, typer.Option("--mlflow/--no-mlflow", help="Also log the report to MLflow (reports).")
    ] = True,
) -> None:
    """Learning curves (mean ± 1 std over seeds per configuration), a per-run table and the
    latest generalization table (Table I) from run folders or an MLflow experiment."""
    from cnfctl.experiments.inspection.report import report_command

    overrides, runs = _report_args(args or [], experiment, notes, offsets_table)
    where = {"out": out, "export": export, "notes": notes, "offsets_table": offsets_table}
    for line in report_command(overrides, runs, experiment, title, log, **where):
        typer.echo(line)


@app.command("study")
@friendly
def study(
    overrides: Overrides = None,
    report_only: Annotated[
        bool,
        typer.Option(
            "--report-only",
            help="Only regenerate the plans' pages (README.md, LEVERS.md) and learning curves "
            "of the results folder (`results=DIR`, default results/) from the files in it, and "
            "the generated results of ./README.md; `plan=NAME` only that plan's.",
        ),
    ] = False,
    no_train: Annotated[
        bool,
        typer.Option("--no-train", help="Export finished runs, eval-offsets, README; no training."),
    ] = False,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Print what would be skipped/resumed/started.")
    ] = False,
    out: Annotated[
        Path | None, typer.Option(help="With --report-only: write the README here instead.")
    ] = None,
) -> None:
    """The whole study (docs/experiments.md): every entry x seed of a plan, Table I, its page.

    The main plan (conf/study.yaml): the paper's experiment and the best verified settings side
    by side; `plan=levers` (conf/levers.yaml): the levers between them. Restartable: exported
    runs are skipped, finished run folders exported, interrupted ones resumed. Keys of the
    plan's config (seeds=0..2, only, launcher.jobs=2, results=DIR) configure the study; any
    other KEY=VALUE (e.g. algo.use_sde=true) goes to every run.
    """
    from cnfctl.experiments.study import study as st

    if report_only:
        for page in st.report_only(overrides or [], out):
            typer.echo(f"readme: {page}")
        return
    if out is not None:
        raise ConfigError("--out goes with --report-only")
    result = st.run_study(overrides or [], train=not no_train, dry_run=dry_run)
    if result.readme is not None:
        typer.echo(f"readme: {result.readme}")
    if result.exit_code:
        raise typer.Exit(result.exit_code)


@app.command("verify")
@friendly
def verify(
    args: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="RUN...|KEY=VALUE",
            help="RUN: a finished run folder (results/runs/<name>/seed<k>, runs/train/<exp>/<id>) "
            "or a run id. KEY=VALUE: overrides of conf/verify.yaml (epochs=3).",
        ),
    ] = None,
    study: Annotated[
        bool,
        typer.Option("--study", help="Also verify seed 0 of every entry of conf/study.yaml."),
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Also write every line, the command, commit and machine to OUT/README.md."
        ),
    ] = None,
) -> None:
    """Retrain a run's first epochs from its config.yaml and compare them with its metrics.csv;
    re-evaluate its model.zip and compare with final.json (docs/experiments.md, "Checking a run").

    One line per check: `ok`, `MISMATCH` (with both numbers) or `--` (not compared: timing). Exit
    code 1 on any mismatch. Every column but the timing ones must be bit-identical (conf/verify.yaml
    `tolerance` lists exceptions); the output names the code files changed since the run's commit.
    model.zip is loaded without unpickling (`trust=true`: also one only unpickling could load).
    Defaults are in conf/verify.yaml.
    """
    from cnfctl.experiments.inspection.verify import run_verify

    overrides, refs = split_overrides(args or [])
    code = run_verify(refs, overrides, typer.echo, study=study, out=out)
    if code:
        raise typer.Exit(code)


# --- evaluation, playback and the MLflow UI (cnfctl/experiments/evaluation/, inspection/) -----


def _runs_override(overrides: list[str]) -> list[str]:
    """``runs=ID,ID`` (a Hydra sweep) -> ``runs=['ID','ID']`` (ids stay strings)."""
    out = []
    for ov in overrides:
        key, _, value = ov.partition("=")
        if key == "runs" and "," in value and not value.startswith(("[", "'", '"')):
            value = "[" + ",".join(f"'{v.strip()}'" for v in value.split(",")) + "]"
        out.append(f"{key}={value}" if key == "runs" else ov)
    return out


@app.command("eval-offsets")
@friendly
def eval_offsets(overrides: Overrides = None) -> None:
    """Table I (docs/experiments.md): the best run per policy at start offsets ±z.

    `runs=ID,ID` picks runs; `trials=10`, `offsets=[0.05,0.1]` (start offsets ±z in m),
    `runs_dir=results/NAME`. A run's model.zip is loaded without unpickling it (rebuilt from
    its config.yaml and tensors); one only unpickling could load is refused unless `trust=true`
    (README, "Runs from others").

    Defaults are in conf/eval_offsets.yaml (and conf/env/dual_arm.yaml, e.g. `env.horizon=250`).
    """
    from cnfctl.config import compose
    from cnfctl.experiments.evaluation.evaluate import eval_offsets as run_eval

    result = run_eval(compose("eval_offsets", _runs_override(overrides or [])))
    typer.echo(result.table, nl=False)
    typer.echo(f"table: {result.out / TABLE_MD}")
    typer.echo(f"mlflow run: {result.mlflow_run_id}")


@app.command("eval-heldout")
@friendly
def eval_heldout(overrides: Overrides = None) -> None:
    """The precise final evaluation (docs/experiments.md): held-out starts, 95 % intervals.

    Re-evaluates every finished run below `runs_dir` (default results/runs) that lacks the
    held-out keys in its final.json and adds them (other keys unchanged); `controller=[scripted,
    linear_best]` also evaluates the reference controllers. Models are loaded without
    unpickling (`trust=true`: also those only unpickling could load; README, "Runs from
    others"). Defaults: conf/eval_heldout.yaml.
    """
    from cnfctl.config import compose
    from cnfctl.experiments.evaluation.heldout_eval import eval_heldout as run_eval

    out, table, rid = run_eval(compose("eval_heldout", overrides or []))
    typer.echo(table, nl=False)
    typer.echo(f"table: {out / TABLE_MD}")
    typer.echo(f"mlflow run: {rid}")


@app.command("play")
@friendly
def play(
    run: Annotated[
        str,
        typer.Argument(
            metavar="RUN", help="A run folder (with model.zip) or a run id.", show_default=False
        ),
    ],
    overrides: Overrides = None,
    offset: Annotated[
        float | None,
        conf_option(PLAY, "offset"),
    ] = None,
    episodes: Annotated[int | None, conf_option(PLAY, "episodes")] = None,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default: runs/play/...).")
    ] = None,
) -> None:
    """Roll out a trained policy deterministically; write a GIF, print distance and success.

    The model.zip is loaded without unpickling it (rebuilt from the run's config.yaml and
    tensors); one only unpickling could load is refused unless `trust=true`, which unpickles it
    and so can run code of whoever made it (README, "Runs from others"). Defaults are in
    conf/play.yaml.
    """
    from cnfctl.config import compose
    from cnfctl.experiments.inspection.play import play as run_play

    opts = option_overrides(offset=offset, episodes=episodes, out=out)
    result = run_play(compose("play", [f"run='{run}'", *(overrides or []), *opts]))
    for i, ep in enumerate(result.episodes):
        typer.echo(
            f"episode {i}: return {ep['return']:.1f}, final distance {ep['distance'] * 100:.2f} cm,"
            f" success {ep['success']}"
        )
    n, k = len(result.episodes), sum(result.successes)
    typer.echo(f"inserted {k}/{n}; gif, episodes.csv and config.yaml in {result.gif.parent}")


@app.command("ui")
@friendly
def ui(
    overrides: Overrides = None,
    port: Annotated[str | None, typer.Option(hidden=True)] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Print the command and the port, do not start.")
    ] = False,
) -> None:
    """The MLflow UI on the project's store (tracking.uri), bound to 127.0.0.1.

    Every experiment opens on its runs table in the view `cnfctl`: the final eval success (on
    a configuration's aggregate run its mean ± std over seeds) beside the held-out success, the
    eval return beside the training return, the seeds done; the run names lead with policy,
    learner and seed. `train` also opens in a chart view that leads with
    success and return, the seeds grouped by policy (docs/experiments.md, "Comparing runs in
    the MLflow UI"). The links are printed once the server answers (about 5 s). Ctrl-C or
    SIGTERM stops the server and all its processes. Defaults are in conf/ui.yaml; the port is
    given as `port=N`, e.g. `cnfctl ui tracking.uri=sqlite:///other.db port=5001`.
    """
    from cnfctl.config import compose
    from cnfctl.experiments.inspection.ui import serve
    from cnfctl.schema import command_config
    from cnfctl.tracking import ui_command

    if port is not None:
        raise ConfigError(f"give the port as port={port} (conf/ui.yaml), not --port")
    cfg = command_config(compose("ui", overrides or []))  # typed and checked (port in range)
    uri, port_number = cfg.tracking.uri, cfg.port
    cmd = ui_command(uri, port_number)
    if dry_run:
        typer.echo(f"would serve {uri} on 127.0.0.1:{port_number}")
        typer.echo(" ".join(cmd))
        return
    raise typer.Exit(serve(uri, port_number, say=typer.echo))


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())

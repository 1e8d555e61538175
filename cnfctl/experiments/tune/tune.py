"""Hyperparameter studies: ``cnfctl tune policy=cnf_ti [OVERRIDES...]`` (Optuna TPE, median pruner).

:func:`run_tune` is what the command calls:

1. ``conf/tune.yaml`` (the training groups plus a ``tune`` block) is composed with the overrides
   and the search space ``conf/tune/<tune.space>.yaml`` is read and checked: every key must be a
   training key under ``algo``/``controller``/``flow``/``policy``, every range non-empty
   (``low < high``, ``low > 0`` when ``log``), every choice list non-empty, and every bound and
   choice must pass :func:`cnfctl.schema.parse`
   (:mod:`cnfctl.experiments.tune.space`). Any mistake is a one-line
   :class:`~cnfctl.errors.ConfigError` before a study, a run or a trial exists.
2. The Optuna study ``tune.study`` is created or continued in the SQLite file ``tune.storage``
   (default ``runs/tune/optuna.db``). A rerun continues it: COMPLETE and PRUNED trials count toward
   ``tune.trials``; trials left RUNNING by a killed process are marked FAIL and not counted,
   and a trial stopped before it ended has its settings queued to be tried again. The
   study remembers its budget, search space and base config; a rerun with different ones is
   refused (use another ``tune.study``).
3. Each trial is a short training run (``tune.budget`` env steps, rounded up to whole epochs):
   the parent process asks TPE for the trial's settings, creates its tracked child run (under
   one parent run per study, reused by reruns), and runs
   :func:`cnfctl.experiments.launch.job.train_one` through
   :func:`cnfctl.experiments.launch.launchers.map_calls` (``launcher=serial|local|slurm``), in
   rounds of ``launcher.jobs`` trials. The training job reports every epoch's value to the study's
   storage and stops when the median pruner says so (status KILLED, tag
   ``tune.state=PRUNED``).
4. Objective (maximized): the mean training success rate over the last ``tune.objective_epochs``
   epochs plus ``tune.return_weight`` x their mean return (a tie-break). Deterministic evaluations
   are logged but not optimized; Table I (docs/experiments.md) is never an objective.
5. The best trial's settings are written as ``conf/tuned/<study>.yaml`` (or ``tune.write_to``),
   which ``cnfctl train tuned=<study>`` composes; ``summary.md`` (best value, top trials,
   parameter importances) and ``importance.png`` go to ``<tune.out>/<study>/`` and are logged to
   the parent run (:mod:`cnfctl.experiments.tune.report`).

Fairness: trials and budget are set in ``conf/tune.yaml`` for all policies alike (a search space
file holds only ``params``), so ``nn`` is tuned as hard as the CNF policies.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cnfctl import config_diff, runs, tracking
from cnfctl.config import compose, expand_sweep, to_flat_dict
from cnfctl.envs.factory import check_env
from cnfctl.errors import ConfigError, first_line, require
from cnfctl.experiments.launch.job import train_one
from cnfctl.experiments.launch.launchers import map_calls, validate_launcher
from cnfctl.experiments.launch.sweep import absolute_paths, check_outputs
from cnfctl.experiments.tune.report import TuneResult, counted, finish, short
from cnfctl.experiments.tune.space import Setup, load_space, set_values, space_file
from cnfctl.learners import registry
from cnfctl.learners.loop import steps_per_epoch
from cnfctl.learners.stop import STOP, graceful_stop
from cnfctl.outputs import check_writable
from cnfctl.schema import TrainConfig, as_dict, command_config, parse
from cnfctl.schema.commands import TuneConfig, TuneSettings

#: Keys of the base config that may differ between reruns of one study.
VOLATILE = (*config_diff.MACHINE_KEYS, "experiment")


# ----------------------------------------------------------------------------- setup


def prepare(overrides: Sequence[str], env_check: bool = True) -> Setup:
    """Compose ``conf/tune.yaml`` with ``overrides`` and check everything (creates nothing):
    the config is typed and checked once (:class:`~cnfctl.schema.commands.TuneConfig`, ``tune.*``
    included), its training part is the base config of every trial."""
    points = expand_sweep(list(overrides))
    require(
        len(points) == 1,
        "cnfctl tune takes one configuration, not a sweep (run one `cnfctl tune` per policy)",
    )
    typed: TuneConfig = command_config(compose("tune", points[0]))
    tune, cfg = typed.tune, training_part(typed)
    if tune.space is None:
        tune.space = default_name(cfg)
    if tune.study is None:
        tune.study = default_name(cfg)
    epochs = max(1, math.ceil(tune.budget / steps_per_epoch(cfg)))
    cfg.train.epochs = epochs
    cfg = absolute_paths(parse(cfg))
    validate_launcher(cfg.launcher)
    path = space_file(tune.space)
    space = load_space(path, as_dict(cfg))
    storage = Path(tune.storage).resolve()
    check_outputs(cfg)  # before the study, its storage or any run exists
    check_writable(storage.parent, "tune.storage")
    check_writable(Path(tune.out), "tune.out")
    if env_check:
        check_env(cfg.env, cfg.train.eval_seed)
    return Setup(cfg, tune, space, path, f"sqlite:///{storage}", epochs, list(points[0]))


def training_part(typed: TuneConfig) -> TrainConfig:
    """The training config of ``cnfctl tune``'s config (all but ``tune.*``)."""
    import dataclasses

    return TrainConfig(**{f.name: getattr(typed, f.name) for f in dataclasses.fields(TrainConfig)})


def default_name(cfg: TrainConfig) -> str:
    """The search space and study of a policy and learner: ``cnf_ti`` (PPO), ``ars_cnf_ti``."""
    return registry.study_prefix(cfg.algo.name) + cfg.policy.name


def _fingerprint(setup: Setup) -> dict[str, Any]:
    """What a rerun must share with the study: budget, space, objective, base config."""
    t, base = setup.tune, as_dict(setup.cfg)
    return {
        "budget": t.budget,
        "epochs": setup.epochs,
        "objective_epochs": t.objective_epochs,
        "return_weight": t.return_weight,
        "space": {p.key: str(p.distribution()) for p in setup.space},
        "config": {k: str(v) for k, v in config_diff.comparable(base, VOLATILE).items()},
    }


# ----------------------------------------------------------------------------- the study


def storage(url: str) -> Any:
    """Optuna's RDB storage on a SQLite file, waiting for locks (parallel workers report)."""
    import optuna

    Path(url[len("sqlite:///") :]).parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}})


def pruner(tune: TuneSettings) -> Any:
    import optuna

    return optuna.pruners.MedianPruner(
        n_startup_trials=tune.pruner.startup_trials,
        n_warmup_steps=tune.pruner.warmup_epochs,
    )


def sampler(tune: TuneSettings, number: int) -> Any:
    """TPE seeded by ``tune.seed`` and the trial number (a rerun samples as a straight run)."""
    import optuna

    return optuna.samplers.TPESampler(n_startup_trials=tune.startup_trials, seed=tune.seed + number)


def open_study(setup: Setup) -> Any:
    """Create or continue the study; refuse a rerun whose budget, space or config differ."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    name = str(setup.tune.study)
    study = optuna.create_study(
        storage=storage(setup.storage),
        study_name=name,
        direction="maximize",
        sampler=sampler(setup.tune, 0),
        pruner=pruner(setup.tune),
        load_if_exists=True,
    )
    mine = _fingerprint(setup)
    theirs = study.user_attrs.get("cnfctl.fingerprint")
    if theirs is None:
        study.set_user_attr("cnfctl.fingerprint", mine)
    elif theirs != mine:
        diff = config_diff.first_difference(theirs, mine, ignore=(), common_only=False)
        raise ConfigError(
            f"study '{name}' in {setup.storage} was run with another setting "
            f"({diff or 'other settings'}); rerun with the same settings, or start another "
            "study (tune.study=NEW)"
        )
    return study


def trial_id(url: str, study_name: str, number: int) -> int:
    """The storage's id of trial ``number`` of a study (what ``optuna.trial.Trial`` takes)."""
    st = storage(url)
    return st.get_trial_id_from_study_id_trial_number(st.get_study_id_from_name(study_name), number)


def recover(study: Any, url: str) -> list[str]:
    """Mark trials left RUNNING by a killed process FAIL (they do not count toward
    ``tune.trials``) and queue their settings again (:func:`retry_later`); return the ids of
    their tracked runs. ``url`` is the study's storage."""
    from optuna.trial import TrialState

    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    st = storage(url)
    for t in stale:
        tid = trial_id(url, study.study_name, t.number)
        st.set_trial_system_attr(tid, "fail_reason", "left unfinished")
        st.set_trial_state_values(tid, TrialState.FAIL)
        retry_later(study, t)
    return [t.user_attrs["mlflow_run_id"] for t in stale if "mlflow_run_id" in t.user_attrs]


def retry_later(study: Any, trial: Any) -> None:
    """Queue the settings of a trial that was stopped before it ended (SIGTERM, Ctrl-C, a killed
    process): the next trial asked, in this run of the study or a rerun, tries them again
    (user attribute ``cnfctl.retry_of``: the stopped trial's number)."""
    if trial.params:
        study.enqueue_trial(dict(trial.params), user_attrs={"cnfctl.retry_of": trial.number})


def epoch_value(row: dict[str, Any], return_weight: float) -> float:
    """The per-epoch value the pruner sees: success rate + return_weight x mean return."""
    return float(row["success_rate"]) + return_weight * float(row["return_mean"])


def objective(rows: Sequence[dict[str, Any]], tune: TuneSettings) -> float:
    """Mean of :func:`epoch_value` over the last ``tune.objective_epochs`` epochs."""
    last = list(rows)[-tune.objective_epochs :]
    return _mean([epoch_value(r, tune.return_weight) for r in last])


def _last_means(rows: Sequence[dict[str, Any]], tune: TuneSettings) -> dict[str, float]:
    """Mean training success rate and return over the objective's epochs (for the summary)."""
    last = list(rows)[-tune.objective_epochs :]
    return {k: _mean([float(r[k]) for r in last]) for k in ("success_rate", "return_mean")}


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(sum(finite) / len(finite)) if finite else math.nan


def run_trial(cfg: TrainConfig, run_id: str, ref: dict[str, Any]) -> dict[str, Any]:
    """The job of one trial (any launcher's process): train, report each epoch, stop if pruned.

    ``ref`` names the study (``study``, ``storage``, the trial's number ``trial``, ``tune``).
    Returns the :class:`~cnfctl.learners.loop.RunResult` as a dict, the epoch rows and whether
    it was pruned.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(
        study_name=ref["study"],
        storage=storage(ref["storage"]),
        sampler=optuna.samplers.RandomSampler(),
        pruner=pruner(ref["tune"]),
    )
    trial = optuna.trial.Trial(study, trial_id(ref["storage"], ref["study"], ref["trial"]))
    weight = ref["tune"].return_weight
    rows: list[dict[str, Any]] = []
    pruned = False

    def on_epoch(row: dict[str, Any]) -> bool:
        nonlocal pruned
        rows.append(row)
        value = epoch_value(row, weight)
        if math.isfinite(value):
            trial.report(value, int(row["epoch"]))
        # a trial that has run its whole budget is complete, whatever the pruner says
        pruned = int(row["epoch"]) < cfg.train.epochs and trial.should_prune()
        return pruned

    result = train_one(cfg, run_id, on_epoch=on_epoch)
    return {"result": result.to_dict(), "rows": rows, "pruned": pruned}


# ----------------------------------------------------------------------------- tracked runs


def _parent_run(study: Any, setup: Setup, command: str) -> str:
    """The study's parent run: the one of an earlier invocation if it is in this store."""
    old = study.user_attrs.get("cnfctl.mlflow_parent")
    uri = setup.cfg.tracking.uri
    reusable = old and old.get("uri") == uri
    if reusable and tracking.get_run(old["run_id"]) is not None:
        tracking.set_status(old["run_id"], "RUNNING")
        return str(old["run_id"])
    tags = {
        **tracking.provenance_tags(command, "cnfctl tune"),
        "cnfctl.role": "tune",
        "optuna.study": setup.tune.study,
        "optuna.storage": setup.storage,
        "policy": setup.cfg.policy.name,
    }
    params = {
        **{f"tune.{k}": v for k, v in to_flat_dict(as_dict(setup.tune)).items()},
        "tune.epochs": setup.epochs,
        "tune.space_file": setup.space_file,
        "overrides": " ".join(setup.overrides) or "(none)",
    }
    run_id = tracking.create_run(setup.cfg.experiment, f"tune-{setup.tune.study}", tags, params)
    study.set_user_attr("cnfctl.mlflow_parent", {"uri": uri, "run_id": run_id})
    return run_id


def _trial_run(
    setup: Setup, parent_id: str, cfg: TrainConfig, number: int, values: dict, command: str
) -> str:
    """Create the tracked child run of trial ``number`` and its run folder; return its id."""
    tags = {
        **tracking.provenance_tags(command, "cnfctl tune"),
        "mlflow.parentRunId": parent_id,
        "cnfctl.role": "trial",
        "policy": cfg.policy.name,
        "seed": cfg.seed,
        "optuna.study": setup.tune.study,
        "optuna.trial": number,
        "tune.state": "RUNNING",
        "tune.params": json.dumps(values),
    }
    name = f"{setup.tune.study}-t{number}"
    return tracking.create_run(
        cfg.experiment, name, tags, config=as_dict(cfg), command=command, status="SCHEDULED"
    )


# ----------------------------------------------------------------------------- the loop


def run_tune(overrides: Sequence[str], command: str | None = None) -> TuneResult:
    """``cnfctl tune OVERRIDES...``: validate, continue the study, run missing trials, summarize."""
    setup = prepare(overrides)
    study = open_study(setup)
    stale = recover(study, setup.storage)
    done, target = counted(study), setup.tune.trials
    store = setup.cfg.tracking
    tracking.configure(store.uri, store.artifact_root, store.timeout)
    for run_id in stale:  # left by a killed `cnfctl tune`
        _end_run(run_id, "KILLED", {"tune.state": "FAIL"})
    command = runs.command_line(command)
    parent_id = _parent_run(study, setup, command)
    print(
        f"study {setup.tune.study}: {done}/{target} trials done, {setup.epochs} epoch(s) "
        f"({setup.epochs * steps_per_epoch(setup.cfg)} env steps) each, launcher "
        f"{setup.cfg.launcher.name}, storage {setup.storage}, parent run {parent_id}",
        file=sys.stderr,
    )
    ran, stopped = 0, False
    jobs = setup.cfg.launcher.jobs
    batch: list[_Pending] = []
    with graceful_stop():
        try:
            while done < target and not STOP.requested():
                batch = [
                    _ask(study, setup, parent_id, command) for _ in range(min(jobs, target - done))
                ]
                outs = _run_batch(batch, setup)
                states = [
                    _tell(study, setup, p, o, e) for p, (o, e) in zip(batch, outs, strict=True)
                ]
                ran += len(batch)
                done = counted(study)
                if all(s == "FAIL" for s in states) and not STOP.requested():
                    print(
                        "every trial of the last round failed (error.txt in their run folders); "
                        "stopping the study (a rerun continues it)",
                        file=sys.stderr,
                    )
                    break
            stopped = done < target
        except BaseException:
            recover(study, setup.storage)
            for p in batch:
                _end_run(p.run_id, "KILLED")
            _end_run(parent_id, "KILLED", force=True)
            raise
    result = finish(study, setup, parent_id, ran, stopped)
    _end_run(parent_id, "KILLED" if stopped else "FINISHED", force=True)
    return result


@dataclass
class _Pending:
    trial: Any
    cfg: TrainConfig
    run_id: str
    values: dict[str, Any]


def _ask(study: Any, setup: Setup, parent_id: str, command: str) -> _Pending:
    """Sample one trial's settings (TPE, in this process) and create its tracked run."""
    dists = {p.key: p.distribution() for p in setup.space}
    study.sampler = sampler(setup.tune, len(study.get_trials(deepcopy=False)))
    trial = study.ask(fixed_distributions=dists)
    values = {p.key: p.decode(trial.params[p.key]) for p in setup.space}
    cfg = parse(set_values(as_dict(setup.cfg), values))  # each trial's config, typed once
    run_id = _trial_run(setup, parent_id, cfg, trial.number, values, command)
    trial.set_user_attr("mlflow_run_id", run_id)
    return _Pending(trial, cfg, run_id, values)


def _run_batch(batch: list[_Pending], setup: Setup) -> list[tuple[dict[str, Any] | None, str]]:
    """Run a round of trials through the launcher; a crashed round fails its trials."""
    ref = {"study": str(setup.tune.study), "storage": setup.storage, "tune": setup.tune}
    calls = [(p.cfg, p.run_id, {**ref, "trial": p.trial.number}) for p in batch]
    try:
        return [(out, "") for out in map_calls(run_trial, calls, setup.cfg.launcher)]
    except Exception as exc:  # noqa: BLE001 - a worker died: its trials FAIL, the study goes on
        return [(None, f"{type(exc).__name__}: {first_line(exc)}") for _ in batch]


def _tell(study: Any, setup: Setup, p: _Pending, out: dict[str, Any] | None, error: str) -> str:
    """Record a finished trial in the study and its tracked run; return its state."""
    from optuna.trial import TrialState

    status = out["result"]["status"] if out else "FAILED"
    value = objective(out["rows"], setup.tune) if out else math.nan
    if out:
        p.trial.set_user_attr("eval_success_rate", out["result"].get("eval_success_rate"))
        for k, v in _last_means(out["rows"], setup.tune).items():
            p.trial.set_user_attr(k, v if math.isfinite(v) else None)
    if out and out["pruned"]:
        study.tell(p.trial, state=TrialState.PRUNED)
        state = "PRUNED"
    elif status == "FINISHED" and math.isfinite(value):
        study.tell(p.trial, value)
        state = "COMPLETE"
    else:
        study.tell(p.trial, state=TrialState.FAIL)
        state = "FAIL"
        error = error or (out["result"]["message"] if out else "") or status
        if status == "KILLED":  # stopped, not broken: its settings are tried again
            retry_later(study, p.trial)
    tracking.set_tags(p.run_id, {"tune.state": state, **({"cnfctl.error": error} if error else {})})
    if math.isfinite(value):
        tracking.log_metrics(p.run_id, {"objective": value})
    # train_one ended its run; a crashed or never-started one is ended here
    tracking.end_run(p.run_id, "FAILED" if out is None else "KILLED")
    shown = ", ".join(f"{k}={short(v)}" for k, v in p.values.items())
    val = f" value {value:.6g}" if math.isfinite(value) else ""
    why = f" — {error}" if state == "FAIL" and error else ""
    print(f"trial {p.trial.number}: {state}{val} ({shown}){why}", file=sys.stderr, flush=True)
    return state


def _end_run(
    run_id: str, status: str, tags: dict[str, str] | None = None, force: bool = False
) -> None:
    """End a tracked run (best effort): set ``tags``; a trial run that has ended already is left
    as it is (``force``: the study's parent run, ended whatever its status)."""
    import contextlib

    with contextlib.suppress(Exception):
        tracking.set_tags(run_id, tags or {})
    tracking.end_run(run_id, status, force=force)

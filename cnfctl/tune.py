"""Hyperparameter studies: ``cnfctl tune policy=cnf_ti [OVERRIDES...]`` (Optuna TPE, median pruner).

:func:`run_tune` is what the command calls:

1. ``conf/tune.yaml`` (the training groups plus a ``tune`` block) is composed with the overrides
   and the search space ``conf/tune/<tune.space>.yaml`` is read and checked: every key must be a
   training key under ``algo``/``controller``/``flow``/``policy``, every range non-empty
   (``low < high``, ``low > 0`` when ``log``), every choice list non-empty, and every bound and
   choice must pass :func:`cnfctl.train.validate`. Any mistake is a one-line
   :class:`~cnfctl.config.ConfigError` before a study, a run or a trial exists.
2. The Optuna study ``tune.study`` is created or continued in the SQLite file ``tune.storage``
   (default ``runs/tune/optuna.db``). A rerun continues it: COMPLETE and PRUNED trials count toward
   ``tune.trials``; trials left RUNNING by a killed process are marked FAIL and not counted. The
   study remembers its budget, search space and base config; a rerun with different ones is
   refused (use another ``tune.study``).
3. Each trial is a short training run (``tune.budget`` env steps, rounded up to whole epochs):
   the parent process asks TPE for the trial's settings, creates its MLflow child run (under one
   parent run per study, reused by reruns), and runs :func:`cnfctl.train.train_one` through the
   launchers of :func:`cnfctl.launch.map_calls` (``launcher=serial|local|slurm``), in rounds of
   ``launcher.jobs`` trials. The training job reports every epoch's value to the study's storage
   and stops when the median pruner says so (status KILLED, tag ``tune.state=PRUNED``).
4. Objective (maximized): the mean training success rate over the last ``tune.objective_epochs``
   epochs plus ``tune.return_weight`` x their mean return (a tie-break). Deterministic evaluations
   are logged but not optimized; the offsets evaluation (SPEC §7) is never an objective.
5. The best trial's settings are written as ``conf/tuned/<study>.yaml`` (or ``tune.write_to``),
   which ``cnfctl train tuned=<study>`` composes; ``summary.md`` (best value, top trials,
   parameter importances) and ``importance.png`` go to ``<tune.out>/<study>/`` and are logged to
   the parent run.

Fairness: trials and budget are set in ``conf/tune.yaml`` for all policies alike (a search space
file holds only ``params``), so ``nn`` is tuned as hard as the CNF policies.
"""

from __future__ import annotations

import copy
import datetime
import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl.config import (
    CONF_DIR,
    ConfigError,
    _did_you_mean,
    _known_keys,
    compose,
    expand_sweep,
    group_options,
    require,
    to_flat_dict,
)

#: Config groups a search space may tune (a trial's task, budget and bookkeeping stay fixed).
TUNABLE = ("algo", "controller", "flow", "policy")
#: Keys that are never tuned (they pick the policy itself).
FIXED = ("policy.name", "policy.kind")
SPEC_FIELDS = {"low", "high", "log", "step", "type", "choices"}
#: Keys of the base config that may differ between reruns of one study.
VOLATILE = ("launcher", "tracking", "experiment", "train.out", "train.progress")


@dataclass
class Param:
    """One dimension of a search space: a float or int range, or a list of choices."""

    key: str
    kind: str  # float | int | categorical
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: list[Any] = field(default_factory=list)

    def distribution(self) -> Any:
        """The Optuna distribution (choices that are lists are encoded as JSON strings)."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.kind == "categorical":
            return CategoricalDistribution([_encode(c) for c in self.choices])
        if self.kind == "int":
            return IntDistribution(int(self.low), int(self.high), log=self.log, step=self.step or 1)
        return FloatDistribution(float(self.low), float(self.high), log=self.log, step=self.step)

    def decode(self, value: Any) -> Any:
        """A sampled value as the config value (JSON-encoded choices back to lists)."""
        if self.kind == "categorical" and isinstance(value, str):
            for c in self.choices:
                if _encode(c) == value:
                    return c
        return value

    def corners(self) -> list[Any]:
        """The values that bound this dimension (range ends, or every choice)."""
        return list(self.choices) if self.kind == "categorical" else [self.low, self.high]


@dataclass
class Setup:
    """A validated study: the base training config of its trials and the ``tune`` block."""

    cfg: dict[str, Any]
    tune: dict[str, Any]
    space: list[Param]
    space_file: Path
    storage: str
    epochs: int
    overrides: list[str]


@dataclass
class TuneResult:
    study: str
    parent_run_id: str
    ran: int
    done: int
    best_value: float | None
    tuned: Path | None
    summary: str
    out: Path
    stopped: bool = False


def _encode(choice: Any) -> Any:
    if choice is None or isinstance(choice, bool | int | float | str):
        return choice
    return json.dumps(choice)


# ----------------------------------------------------------------------------- search space


def space_file(name: str) -> Path:
    """``conf/tune/<name>.yaml``, or ``name`` itself if it is a path to a YAML file."""
    if name.endswith((".yaml", ".yml")) or "/" in name:
        path = Path(name)
    else:
        path = CONF_DIR / "tune" / f"{name}.yaml"
    if not path.is_file():
        options = group_options("tune")
        raise ConfigError(
            f"no search space {path} (tune.space={name!r}; in conf/tune/: "
            f"{', '.join(options) or 'none'}{_did_you_mean(name, options)})"
        )
    return path


def load_space(path: Path, cfg: dict[str, Any]) -> list[Param]:
    """Read and check a search space against the training config ``cfg`` (one-line errors)."""
    from omegaconf import OmegaConf

    try:
        data = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except Exception as exc:  # noqa: BLE001 - YAML syntax etc.
        raise ConfigError(f"search space {path}: cannot read it ({_first(exc)})") from None
    where = f"search space {path}"
    require(isinstance(data, dict), f"{where}: must be a mapping with a 'params' key")
    extra = sorted(set(data) - {"params"})
    require(
        not extra,
        f"{where}: unknown top-level key '{extra[0] if extra else ''}' (only 'params'; trials and "
        "budget are set in conf/tune.yaml, the same for every policy)",
    )
    params = data.get("params")
    require(isinstance(params, dict) and params, f"{where}: 'params' must be a non-empty mapping")
    known = [k for k in _known_keys(OmegaConf.create(cfg)) if k.split(".")[0] in TUNABLE]
    space = [_param(str(key), spec, cfg, known, where) for key, spec in params.items()]
    _check_corners(space, cfg, where)
    return space


def _param(key: str, spec: Any, cfg: dict[str, Any], known: list[str], where: str) -> Param:
    from omegaconf import OmegaConf

    require(
        key.split(".")[0] in TUNABLE and key not in FIXED,
        f"{where}: '{key}' cannot be tuned (only keys under {', '.join(TUNABLE)}, "
        f"not {', '.join(FIXED)}; the task and the budget are the same for every trial)",
    )
    value = OmegaConf.select(OmegaConf.create(cfg), key, default=None, throw_on_missing=False)
    exists = key in known
    require(exists, f"{where}: unknown config key '{key}'{_did_you_mean(key, known)}")
    require(
        not OmegaConf.is_dict(value),
        f"{where}: '{key}' is a group of keys; tune its leaves (e.g. '{key}.…')",
    )
    require(
        isinstance(spec, dict),
        f"{where}: '{key}' must be {{low: A, high: B}} or {{choices: [...]}}, got {spec!r}",
    )
    unknown = sorted(set(spec) - SPEC_FIELDS)
    require(
        not unknown,
        f"{where}: '{key}' has an unknown field '{unknown[0] if unknown else ''}'"
        f"{_did_you_mean(unknown[0], sorted(SPEC_FIELDS)) if unknown else ''} "
        f"(allowed: {', '.join(sorted(SPEC_FIELDS))})",
    )
    if "choices" in spec:
        choices = spec["choices"]
        other = sorted(set(spec) - {"choices"})
        require(not other, f"{where}: '{key}' has choices and {', '.join(other)}: give one")
        require(
            isinstance(choices, list) and len(choices) > 0,
            f"{where}: '{key}' has no choices (give a non-empty list)",
        )
        encoded = [_encode(c) for c in choices]
        require(len(set(map(str, encoded))) == len(encoded), f"{where}: '{key}' repeats a choice")
        return Param(key, "categorical", choices=list(choices))
    return _range_param(key, spec, where)


def _range_param(key: str, spec: dict[str, Any], where: str) -> Param:
    require(
        "low" in spec and "high" in spec,
        f"{where}: '{key}' needs low and high (a range) or choices (a list)",
    )
    low, high, log, step = spec["low"], spec["high"], spec.get("log", False), spec.get("step")
    kind = spec.get("type", "float")
    require(kind in ("float", "int"), f"{where}: '{key}' type={kind!r} (choose float or int)")
    numbers = (low, high) + (() if step is None else (step,))
    ok = all(isinstance(v, int | float) and not isinstance(v, bool) for v in numbers)
    require(
        ok and all(math.isfinite(v) for v in numbers), f"{where}: '{key}' bounds must be numbers"
    )
    if kind == "int":
        ints = all(isinstance(v, int) or float(v).is_integer() for v in numbers)
        require(ints, f"{where}: '{key}' has type int but non-integer bounds")
        low, high = int(low), int(high)
        step = None if step is None else int(step)
    require(
        low <= high,
        f"{where}: '{key}' has low={low} > high={high} (the range is empty)",
    )
    require(
        low < high, f"{where}: '{key}' has low = high = {low} (an empty range: nothing to tune)"
    )
    require(isinstance(log, bool), f"{where}: '{key}' log={log!r} must be true or false")
    require(not log or low > 0, f"{where}: '{key}' is log-uniform but low={low} is not > 0")
    require(step is None or step > 0, f"{where}: '{key}' step={step} must be > 0")
    require(step is None or not log, f"{where}: '{key}' cannot have both step and log")
    return Param(key, kind, low=low, high=high, log=log, step=step)


def _check_corners(space: list[Param], cfg: dict[str, Any], where: str) -> None:
    """Every range end and every choice, one at a time, must be a valid training config."""
    from cnfctl.train import validate

    for p in space:
        for value in p.corners():
            trial = set_values(cfg, {p.key: value})
            try:
                validate(trial)
            except ConfigError as exc:
                raise ConfigError(f"{where}: '{p.key}' = {value!r} is not allowed: {exc}") from None


def set_values(cfg: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of ``cfg`` with ``{"a.b": v}`` set (keys must exist)."""
    out = copy.deepcopy(cfg)
    for key, value in values.items():
        *head, last = key.split(".")
        node = out
        for part in head:
            node = node[part]
        node[last] = copy.deepcopy(value)
    return out


# ----------------------------------------------------------------------------- setup


def prepare(overrides: Sequence[str], env_check: bool = True) -> Setup:
    """Compose ``conf/tune.yaml`` with ``overrides`` and check everything (creates nothing)."""
    from omegaconf import OmegaConf

    from cnfctl.launch import absolute_paths, validate_launcher
    from cnfctl.train import check_env, steps_per_epoch, validate

    points = expand_sweep(list(overrides))
    require(
        len(points) == 1,
        "cnfctl tune takes one configuration, not a sweep (run one `cnfctl tune` per policy)",
    )
    cfg = OmegaConf.to_container(compose("tune", points[0]), resolve=True)
    assert isinstance(cfg, dict)
    tune = cfg.pop("tune")
    for key in ("space", "study"):
        if tune[key] is None:
            tune[key] = default_name(cfg)
    _validate_tune(tune)
    per_epoch = steps_per_epoch(cfg)
    epochs = max(1, math.ceil(int(tune["budget"]) / per_epoch))
    cfg["train"]["epochs"] = epochs
    validate(cfg)
    validate_launcher(cfg["launcher"])
    cfg = absolute_paths(cfg)
    path = space_file(str(tune["space"]))
    space = load_space(path, cfg)
    storage = Path(str(tune["storage"])).resolve()
    if env_check:
        check_env(cfg)
    return Setup(cfg, tune, space, path, f"sqlite:///{storage}", epochs, list(points[0]))


def default_name(cfg: dict[str, Any]) -> str:
    """The search space and study of a policy and learner: ``cnf_ti`` (PPO), ``ars_cnf_ti``."""
    name = str(cfg["policy"]["name"])
    return name if cfg["algo"]["name"] == "ppo" else f"{cfg['algo']['name']}_{name}"


def _validate_tune(t: dict[str, Any]) -> None:
    def positive_int(key: str, minimum: int = 1) -> None:
        v = t[key] if "." not in key else t["pruner"][key.split(".")[1]]
        require(
            isinstance(v, int) and not isinstance(v, bool) and v >= minimum,
            f"tune.{key}={v!r} must be an integer >= {minimum}",
        )

    for key in ("trials", "budget", "objective_epochs", "top"):
        positive_int(key)
    for key in ("startup_trials", "pruner.startup_trials", "pruner.warmup_epochs"):
        positive_int(key, 0)
    w = t["return_weight"]
    require(
        isinstance(w, int | float) and not isinstance(w, bool) and w >= 0,
        f"tune.return_weight={w!r} must be a number >= 0",
    )
    require(str(t["study"]).strip() != "", "tune.study must not be empty")


def _fingerprint(setup: Setup) -> dict[str, Any]:
    """What a rerun must share with the study: budget, space, objective, base config."""
    flat = to_flat_dict(setup.cfg)
    base = {
        k: v for k, v in flat.items() if not any(k == p or k.startswith(p + ".") for p in VOLATILE)
    }
    t = setup.tune
    return {
        "budget": t["budget"],
        "epochs": setup.epochs,
        "objective_epochs": t["objective_epochs"],
        "return_weight": t["return_weight"],
        "space": {p.key: str(p.distribution()) for p in setup.space},
        "config": {k: str(v) for k, v in base.items()},
    }


# ----------------------------------------------------------------------------- the study


def storage(url: str) -> Any:
    """Optuna's RDB storage on a SQLite file, waiting for locks (parallel workers report)."""
    import optuna

    Path(url[len("sqlite:///") :]).parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}})


def pruner(tune: dict[str, Any]) -> Any:
    import optuna

    return optuna.pruners.MedianPruner(
        n_startup_trials=int(tune["pruner"]["startup_trials"]),
        n_warmup_steps=int(tune["pruner"]["warmup_epochs"]),
    )


def sampler(tune: dict[str, Any], number: int) -> Any:
    """TPE seeded by ``tune.seed`` and the trial number (a rerun samples as a straight run)."""
    import optuna

    return optuna.samplers.TPESampler(
        n_startup_trials=int(tune["startup_trials"]), seed=int(tune["seed"]) + number
    )


def open_study(setup: Setup) -> Any:
    """Create or continue the study; refuse a rerun whose budget, space or config differ."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    name = str(setup.tune["study"])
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
        raise ConfigError(
            f"study '{name}' in {setup.storage} was run with {_first_difference(theirs, mine)}; "
            "rerun with the same settings, or start another study (tune.study=NEW)"
        )
    return study


def _first_difference(old: dict[str, Any], new: dict[str, Any]) -> str:
    a, b = to_flat_dict(old), to_flat_dict(new)
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            return f"{key}={a.get(key, '(unset)')} (now {b.get(key, '(unset)')})"
    return "other settings"


def recover(study: Any) -> list[str]:
    """Mark trials left RUNNING/WAITING by a killed process FAIL (they do not count toward
    ``tune.trials`` and are redone); return the ids of their MLflow runs."""
    from optuna.trial import TrialState

    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING))
    for t in stale:
        study._storage.set_trial_system_attr(t._trial_id, "fail_reason", "left unfinished")
        study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
    return [t.user_attrs["mlflow_run_id"] for t in stale if "mlflow_run_id" in t.user_attrs]


def counted(study: Any) -> int:
    """Trials that count toward ``tune.trials``: COMPLETE and PRUNED."""
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def epoch_value(row: dict[str, Any], return_weight: float) -> float:
    """The per-epoch value the pruner sees: success rate + return_weight x mean return."""
    return float(row["success_rate"]) + return_weight * float(row["return_mean"])


def objective(rows: Sequence[dict[str, Any]], tune: dict[str, Any]) -> float:
    """Mean of :func:`epoch_value` over the last ``tune.objective_epochs`` epochs."""
    last = list(rows)[-int(tune["objective_epochs"]) :]
    return _mean([epoch_value(r, float(tune["return_weight"])) for r in last])


def _last_means(rows: Sequence[dict[str, Any]], tune: dict[str, Any]) -> dict[str, float]:
    """Mean training success rate and return over the objective's epochs (for the summary)."""
    last = list(rows)[-int(tune["objective_epochs"]) :]
    return {k: _mean([float(r[k]) for r in last]) for k in ("success_rate", "return_mean")}


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(sum(finite) / len(finite)) if finite else math.nan


def run_trial(cfg: dict[str, Any], run_id: str, ref: dict[str, Any]) -> dict[str, Any]:
    """The job of one trial (any launcher's process): train, report each epoch, stop if pruned.

    ``ref`` names the study (``study``, ``storage``, ``trial_id``, ``tune``). Returns the
    :class:`~cnfctl.train.RunResult` as a dict, the epoch rows and whether it was pruned.
    """
    import optuna

    from cnfctl.train import train_one

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(
        study_name=ref["study"],
        storage=storage(ref["storage"]),
        sampler=optuna.samplers.RandomSampler(),
        pruner=pruner(ref["tune"]),
    )
    trial = optuna.trial.Trial(study, ref["trial_id"])
    weight = float(ref["tune"]["return_weight"])
    rows: list[dict[str, Any]] = []
    pruned = False

    def on_epoch(row: dict[str, Any]) -> bool:
        nonlocal pruned
        rows.append(row)
        value = epoch_value(row, weight)
        if math.isfinite(value):
            trial.report(value, int(row["epoch"]))
        # a trial that has run its whole budget is complete, whatever the pruner says
        pruned = int(row["epoch"]) < int(cfg["train"]["epochs"]) and trial.should_prune()
        return pruned

    result = train_one(cfg, run_id, on_epoch=on_epoch)
    return {"result": result.to_dict(), "rows": rows, "pruned": pruned}


# ----------------------------------------------------------------------------- MLflow runs


def _parent_run(study: Any, setup: Setup, command: str) -> str:
    """The study's MLflow parent run: the one of an earlier invocation if it is in this store."""
    from mlflow.entities import Param as MlParam

    from cnfctl import tracking
    from cnfctl.launch import provenance_tags
    from cnfctl.train import _client

    client = _client()
    old = study.user_attrs.get("cnfctl.mlflow_parent")
    if old and old.get("uri") == setup.cfg["tracking"]["uri"]:
        try:
            client.get_run(old["run_id"])
            tracking.retry(lambda: client.update_run(old["run_id"], status="RUNNING"))
            return str(old["run_id"])
        except Exception:  # noqa: BLE001 - deleted, or another store: start a new parent
            pass
    exp = tracking.experiment_id(str(setup.cfg["experiment"]))
    tags = {
        **provenance_tags(command),
        "mlflow.source.name": "cnfctl tune",
        "cnfctl.role": "tune",
        "optuna.study": str(setup.tune["study"]),
        "optuna.storage": setup.storage,
        "policy": str(setup.cfg["policy"]["name"]),
    }
    run = tracking.retry(
        lambda: client.create_run(exp, run_name=f"tune-{setup.tune['study']}", tags=tags)
    )
    run_id = run.info.run_id
    params = [MlParam(f"tune.{k}", str(v)[:6000]) for k, v in to_flat_dict(setup.tune).items()]
    params += [
        MlParam("tune.epochs", str(setup.epochs)),
        MlParam("tune.space_file", str(setup.space_file)),
        MlParam("overrides", " ".join(setup.overrides) or "(none)"),
    ]
    tracking.retry(lambda: client.log_batch(run_id, params=params))
    study.set_user_attr(
        "cnfctl.mlflow_parent", {"uri": setup.cfg["tracking"]["uri"], "run_id": run_id}
    )
    return run_id


def _trial_run(
    setup: Setup, parent_id: str, cfg: dict[str, Any], number: int, values: dict, command: str
) -> str:
    """Create the MLflow child run of trial ``number`` and its run folder; return its id."""
    from mlflow.entities import Param as MlParam
    from omegaconf import OmegaConf

    from cnfctl import runs, tracking
    from cnfctl.launch import provenance_tags
    from cnfctl.train import _client

    client = _client()
    exp = tracking.experiment_id(str(cfg["experiment"]))
    tags = {
        **provenance_tags(command),
        "mlflow.source.name": "cnfctl tune",
        "mlflow.parentRunId": parent_id,
        "cnfctl.role": "trial",
        "policy": str(cfg["policy"]["name"]),
        "seed": str(cfg["seed"]),
        "optuna.study": str(setup.tune["study"]),
        "optuna.trial": str(number),
        "tune.state": "RUNNING",
        "tune.params": json.dumps(values),
    }
    name = f"{setup.tune['study']}-t{number}"
    run_id = tracking.retry(lambda: client.create_run(exp, run_name=name, tags=tags)).info.run_id
    params = [MlParam(k, str(v)[:6000]) for k, v in to_flat_dict(cfg).items()]
    for i in range(0, len(params), 100):
        tracking.retry(lambda b=params[i : i + 100]: client.log_batch(run_id, params=b))
    folder = runs.run_dir(cfg, run_id)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(cfg)))
    (folder / "command.txt").write_text(command + "\n")
    tracking.retry(lambda: client.set_tag(run_id, "cnfctl.run_dir", str(folder)))
    tracking.retry(lambda: client.update_run(run_id, status="SCHEDULED"))
    return run_id


# ----------------------------------------------------------------------------- the loop


@dataclass
class _Pending:
    trial: Any
    cfg: dict[str, Any]
    run_id: str
    values: dict[str, Any]


def _ask(study: Any, setup: Setup, parent_id: str, command: str) -> _Pending:
    """Sample one trial's settings (TPE, in this process) and create its MLflow run."""
    dists = {p.key: p.distribution() for p in setup.space}
    study.sampler = sampler(setup.tune, len(study.get_trials(deepcopy=False)))
    trial = study.ask(fixed_distributions=dists)
    values = {p.key: p.decode(trial.params[p.key]) for p in setup.space}
    cfg = set_values(setup.cfg, values)
    run_id = _trial_run(setup, parent_id, cfg, trial.number, values, command)
    trial.set_user_attr("mlflow_run_id", run_id)
    return _Pending(trial, cfg, run_id, values)


def _tell(study: Any, setup: Setup, p: _Pending, out: dict[str, Any] | None, error: str) -> str:
    """Record a finished trial in the study and its MLflow run; return its state."""
    from optuna.trial import TrialState

    from cnfctl import tracking
    from cnfctl.train import _client

    client = _client()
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
    tags = {"tune.state": state, **({"cnfctl.error": error[:4000]} if error else {})}
    for k, v in tags.items():
        tracking.retry(lambda k=k, v=v: client.set_tag(p.run_id, k, v))
    if math.isfinite(value):
        tracking.retry(lambda: client.log_metric(p.run_id, "objective", value))
    with _suppress():  # train_one ended its run; a crashed or never-started one is ended here
        if client.get_run(p.run_id).info.status in ("SCHEDULED", "RUNNING"):
            client.set_terminated(p.run_id, status="FAILED" if out is None else "KILLED")
    shown = ", ".join(f"{k}={_fmt(v)}" for k, v in p.values.items())
    val = f" value {value:.6g}" if math.isfinite(value) else ""
    why = f" — {error}" if state == "FAIL" and error else ""
    print(f"trial {p.trial.number}: {state}{val} ({shown}){why}", file=sys.stderr, flush=True)
    return state


def _suppress() -> Any:
    import contextlib

    return contextlib.suppress(Exception)


def _fmt(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def run_tune(overrides: Sequence[str], command: str | None = None) -> TuneResult:
    """``cnfctl tune OVERRIDES...``: validate, continue the study, run missing trials, summarize."""
    from cnfctl import tracking
    from cnfctl.launch import command_line, map_calls
    from cnfctl.train import STOP, graceful_stop

    setup = prepare(overrides)
    study = open_study(setup)
    stale = recover(study)
    done, target = counted(study), int(setup.tune["trials"])
    tracking.configure(setup.cfg["tracking"]["uri"], setup.cfg["tracking"].get("artifact_root"))
    for run_id in stale:  # left by a killed `cnfctl tune`
        _end_run(run_id, "KILLED", {"tune.state": "FAIL"})
    command = command_line(command)
    parent_id = _parent_run(study, setup, command)
    print(
        f"study {setup.tune['study']}: {done}/{target} trials done, {setup.epochs} epoch(s) "
        f"({setup.epochs * _per_epoch(setup)} env steps) each, launcher "
        f"{setup.cfg['launcher']['name']}, storage {setup.storage}, parent run {parent_id}",
        file=sys.stderr,
    )
    ran, stopped = 0, False
    jobs = int(setup.cfg["launcher"]["jobs"])
    batch: list[_Pending] = []
    with graceful_stop():
        try:
            while done < target and not STOP.requested():
                batch = [
                    _ask(study, setup, parent_id, command) for _ in range(min(jobs, target - done))
                ]
                outs = _run_batch(batch, setup, map_calls)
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
            recover(study)
            for p in batch:
                _end_run(p.run_id, "KILLED")
            _end_run(parent_id, "KILLED")
            raise
    result = finish(study, setup, parent_id, ran, stopped)
    _end_run(parent_id, "KILLED" if stopped else "FINISHED")
    return result


def _per_epoch(setup: Setup) -> int:
    from cnfctl.train import steps_per_epoch

    return steps_per_epoch(setup.cfg)


def _run_batch(
    batch: list[_Pending], setup: Setup, map_calls: Any
) -> list[tuple[dict[str, Any] | None, str]]:
    """Run a round of trials through the launcher; a crashed round fails its trials."""
    ref = {"study": str(setup.tune["study"]), "storage": setup.storage, "tune": setup.tune}
    calls = [(p.cfg, p.run_id, {**ref, "trial_id": p.trial._trial_id}) for p in batch]
    try:
        return [(out, "") for out in map_calls(run_trial, calls, setup.cfg["launcher"])]
    except Exception as exc:  # noqa: BLE001 - a worker died: its trials FAIL, the study goes on
        return [(None, f"{type(exc).__name__}: {_first(exc)}") for _ in batch]


def _end_run(run_id: str, status: str, tags: dict[str, str] | None = None) -> None:
    """End an MLflow run (best effort); a trial run that has ended already is left as it is."""
    from cnfctl import tracking
    from cnfctl.train import TERMINAL, _client

    client = _client()
    with _suppress():
        for k, v in (tags or {}).items():
            tracking.retry(lambda k=k, v=v: client.set_tag(run_id, k, v))
        run = client.get_run(run_id)
        if run.data.tags.get("cnfctl.role") == "tune" or run.info.status not in TERMINAL:
            tracking.retry(lambda: client.set_terminated(run_id, status=status))


def _first(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# ----------------------------------------------------------------------------- outputs


def finish(study: Any, setup: Setup, parent_id: str, ran: int, stopped: bool) -> TuneResult:
    """Write the tuned config, summary.md and importance.png; log them to the parent run."""
    from optuna.trial import TrialState

    from cnfctl import tracking
    from cnfctl.train import _client

    name = str(setup.tune["study"])
    out = Path(str(setup.tune["out"])) / name
    out.mkdir(parents=True, exist_ok=True)
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    best = max(complete, key=lambda t: t.value) if complete else None
    tuned = None
    if best is not None:
        dest = setup.tune["write_to"] or CONF_DIR / "tuned" / f"{name}.yaml"
        tuned = write_tuned(Path(str(dest)), best, setup, study)
        (out / "tuned.yaml").write_text(tuned.read_text())
    importances, note = param_importances(study)
    if importances:
        plot_importances(importances, out / "importance.png", name)
    text = summary(study, setup, best, importances, note, tuned)
    (out / "summary.md").write_text(text)
    client = _client()
    for f in ("summary.md", "importance.png", "tuned.yaml"):
        if (out / f).exists():
            tracking.retry(lambda f=f: client.log_artifact(parent_id, str(out / f)))
    if best is not None:
        tracking.retry(lambda: client.log_metric(parent_id, "best_value", float(best.value)))
        tracking.retry(lambda: client.set_tag(parent_id, "tune.best_trial", str(best.number)))
    tracking.retry(lambda: client.log_metric(parent_id, "trials_done", counted(study)))
    return TuneResult(
        study=name,
        parent_run_id=parent_id,
        ran=ran,
        done=counted(study),
        best_value=None if best is None else float(best.value),
        tuned=tuned,
        summary=text,
        out=out,
        stopped=stopped,
    )


def _nested(values: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in values.items():
        *head, last = key.split(".")
        node = out
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def base_settings(setup: Setup) -> dict[str, Any]:
    """The tunable keys the command line set for every trial (e.g. ``algo.sde_full_std=false``),
    with their composed values: they belong to the tuned settings as much as the searched ones."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.create(setup.cfg)
    out: dict[str, Any] = {}
    for ov in setup.overrides:
        key = ov.split("=", 1)[0].lstrip("+~")
        if "." in key and key.split(".")[0] in TUNABLE and key not in FIXED:
            value = OmegaConf.select(cfg, key, default=None)
            out[key] = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
    return out


def write_tuned(dest: Path, best: Any, setup: Setup, study: Any) -> Path:
    """Write the best trial's settings as a ``# @package _global_`` config (atomically)."""
    from omegaconf import OmegaConf

    from cnfctl.runs import git_commit

    values = {**base_settings(setup), **{p.key: p.decode(best.params[p.key]) for p in setup.space}}
    policy = str(setup.cfg["policy"]["name"])
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    header = [
        "# @package _global_",
        f"# Written by `cnfctl tune` (study '{setup.tune['study']}', {setup.storage}).",
        f"# {counted(study)} trials (COMPLETE + PRUNED) of {setup.tune['budget']} env steps "
        f"({setup.epochs} epoch(s)) each; best: trial {best.number}, value {best.value:.6g}",
        "# (mean training success rate over the last "
        f"{setup.tune['objective_epochs']} epochs + {setup.tune['return_weight']} x return).",
        f"# {stamp}, commit {git_commit()}. Use: cnfctl train tuned={dest.stem}",
    ]
    body = {"defaults": [{"override /policy": policy}], **_nested(values)}
    text = "\n".join(header) + "\n" + OmegaConf.to_yaml(OmegaConf.create(body))
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, dest)
    return dest


def param_importances(study: Any) -> tuple[dict[str, float], str]:
    """Optuna's parameter importances (fANOVA), or ``({}, reason)`` when they cannot be had."""
    import optuna
    from optuna.trial import TrialState

    n = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    if n < 2:
        return {}, f"parameter importances need at least 2 complete trials (have {n})"
    try:
        return dict(optuna.importance.get_param_importances(study)), ""
    except Exception as exc:  # noqa: BLE001 - e.g. every trial has the same value
        return {}, f"parameter importances unavailable: {_first(exc)}"


def plot_importances(importances: dict[str, float], path: Path, title: str) -> Path:
    """A horizontal bar chart of the importances."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    items = sorted(importances.items(), key=lambda kv: kv[1])
    fig, ax = plt.subplots(figsize=(6, 0.4 * len(items) + 1.2))
    ax.barh([k for k, _ in items], [v for _, v in items], color="tab:blue")
    ax.set_xlabel("importance (fANOVA, normalized)")
    ax.set_title(f"Parameter importances: study {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def summary(
    study: Any,
    setup: Setup,
    best: Any,
    importances: dict[str, float],
    note: str,
    tuned: Path | None,
) -> str:
    """The study as Markdown: counts, best value and settings, top trials, importances."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    states = {s.name: sum(t.state == s for t in trials) for s in TrialState}
    counts = ", ".join(f"{v} {k}" for k, v in states.items() if v)
    t = setup.tune
    lines = [
        f"# Study {t['study']}",
        "",
        f"- trials: {counted(study)}/{t['trials']} done ({counts or 'none'})",
        f"- budget: {t['budget']} env steps per trial ({setup.epochs} epochs), "
        f"seed {setup.cfg['seed']}",
        f"- objective: mean training success rate over the last {t['objective_epochs']} epochs"
        f" + {t['return_weight']} x mean return (maximized)",
        f"- search space: {setup.space_file}; storage: {setup.storage}",
    ]
    if best is None:
        lines += ["", "No complete trial yet."]
    else:
        lines += [
            "",
            f"**Best value {best.value:.6g}** (trial {best.number}: training success "
            f"{_cell(best.user_attrs.get('success_rate'), '.2f')}, return "
            f"{_cell(best.user_attrs.get('return_mean'), '.1f')})",
            "",
        ]
        lines += [f"- `{p.key}` = {p.decode(best.params[p.key])!r}" for p in setup.space]
        if tuned is not None:
            lines += ["", f"Written to `{tuned}`: `cnfctl train tuned={tuned.stem}`."]
    lines += ["", f"## Top {t['top']} trials", "", *_top_table(study, setup)]
    lines += ["", "## Parameter importances", ""]
    if importances:
        lines += [f"- `{k}`: {v:.3f}" for k, v in importances.items()]
        lines += ["", "![importances](importance.png)"]
    else:
        lines.append(note)
    return "\n".join(lines) + "\n"


#: Trial user attributes shown in the summary table, with their formats.
_COLUMNS = (("success_rate", ".2f"), ("return_mean", ".1f"), ("eval_success_rate", ".2f"))


def _cell(value: Any, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def _top_table(study: Any, setup: Setup) -> list[str]:
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))

    def score(t: Any) -> float:
        if t.value is not None:
            return float(t.value)
        last = t.intermediate_values
        return float(last[max(last)]) if last else -math.inf

    top = sorted(done, key=lambda t: (t.state == TrialState.COMPLETE, score(t)), reverse=True)
    keys = [p.key for p in setup.space]
    head = ["trial", "state", "value", "success", "return", "eval success", *keys]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in top[: int(setup.tune["top"])]:
        a = t.user_attrs
        cells = [
            str(t.number),
            t.state.name,
            "-" if t.value is None else f"{t.value:.6g}",
            *[_cell(a.get(k), f) for k, f in _COLUMNS],
            *[_fmt(p.decode(t.params[p.key])) for p in setup.space],
        ]
        rows.append("| " + " | ".join(cells) + " |")
    return rows

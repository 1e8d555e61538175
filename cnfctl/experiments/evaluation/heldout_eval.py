"""``cnfctl eval-heldout``: the precise final evaluation of finished runs and of the reference
controllers on the held-out starts (docs/experiments.md, "Held-out starts").

:func:`eval_heldout` takes the composed ``conf/eval_heldout.yaml``. Every finished run folder
below ``runs_dir`` (``final.json`` + ``model.zip``) is rolled out deterministically from the
held-out starts (:mod:`cnfctl.learners.heldout`: ``train.heldout_seed + j``, ``j <
train.heldout_episodes``) in the environment of its own ``config.yaml``, and its ``final.json``
gets the keys ``heldout_success_rate``, ``heldout_episodes`` and ``heldout_ci95`` (the 95 % Wilson
interval); its other keys are kept as they are. A run that already has them for that number of
episodes is skipped (``redo=true`` evaluates it again). The reference controllers named by
``controller`` (conf/references.yaml) are rolled out in the ``env`` of this config from the same
held-out starts and from the 20 evaluation starts (``train.eval_seed + j``).

Written into ``out`` (default ``runs/eval_heldout/<timestamp>/``): ``table.md`` and
``table.csv`` (one row per run or reference: success on each set of starts with its interval,
mean time-to-insert), ``episodes.csv`` (one row per episode) and ``config.yaml``; one MLflow run
(experiment ``eval-heldout``) with a metric per row and the files as artifacts.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from cnfctl import runs, tracking, trust
from cnfctl.envs.factory import make_env
from cnfctl.errors import ConfigError, require
from cnfctl.experiments.evaluation.evaluate import finished_runs, load_source, written_config
from cnfctl.experiments.evaluation.references import controller_names
from cnfctl.experiments.launch.launchers import map_calls, validate_launcher
from cnfctl.learners import heldout, safe_load
from cnfctl.learners.registry import algo_of
from cnfctl.outputs import (
    EPISODES,
    TABLE_CSV,
    TABLE_MD,
    atomic_folder,
    check_output,
    default_out,
)
from cnfctl.runs import RunFolder
from cnfctl.schema import as_dict, settings_of
from cnfctl.schema.commands import EvalHeldoutConfig

_FILES = (TABLE_CSV, TABLE_MD, EPISODES, runs.CONFIG)
#: Columns of ``episodes.csv``.
COLUMNS = [
    "label", "run", "starts", "episode", "seed", "is_success", "final_distance", "return",
    "time_to_insert", "start_gap_x", "start_gap_y", "start_gap_z",
]  # fmt: skip
#: Runs are evaluated and their ``final.json`` written in chunks of this many (an interrupted
#: re-evaluation keeps what it finished).
CHUNK = 8


def validate(cfg: EvalHeldoutConfig | DictConfig) -> EvalHeldoutConfig:
    """The typed config of ``conf/eval_heldout.yaml`` (its schema checks every key:
    :class:`~cnfctl.schema.commands.EvalHeldoutConfig`), then the reference controllers and
    the launcher on this machine; a one-line ConfigError at the first problem."""
    cfg = settings_of(EvalHeldoutConfig, cfg)
    heldout.validate_heldout(cfg.train)  # the held-out starts, in the learners' words
    cfg.check()
    trust.apply(cfg.trust)
    refs = controller_names(cfg.controller)  # an unknown name: one line
    require(
        cfg.learned or bool(refs),
        "learned=false needs reference controllers, e.g. controller=[scripted,linear_best]",
    )
    validate_launcher(cfg.launcher)
    return cfg


def episodes_call(
    env_cfg: dict, source: str, algo: str, seeds: list[int], torch_threads: int = 1
) -> list[dict[str, Any]]:
    """The deterministic episodes of one run's model (or reference, ``algo="reference"``) from
    ``reset(seed=s)`` for each of ``seeds``, offset 0, in fresh environments stepped in lockstep
    (:func:`cnfctl.learners.heldout.rollouts`; picklable)."""
    import torch

    torch.set_num_threads(int(torch_threads))
    model = load_source(source, algo)
    return heldout.rollouts(model, _envs(env_cfg, min(heldout.LOCKSTEP, len(seeds))), seeds)


#: Environments of this process by their config: building one costs more than an episode, so
#: the runs evaluated in one process share them (every episode starts from its own seeded reset).
_ENVS: dict[str, list[Any]] = {}


def _envs(env_cfg: dict, n: int) -> list[Any]:
    key = json.dumps(env_cfg, sort_keys=True)
    envs = _ENVS.setdefault(key, [])
    envs += [make_env(env_cfg) for _ in range(n - len(envs))]
    return envs[:n]


def _todo(cfg: EvalHeldoutConfig, n: int) -> list[Any]:
    """The finished runs below ``runs_dir`` to evaluate (all with ``redo``), by folder."""
    if not cfg.learned:
        return []
    records = sorted(finished_runs(Path(cfg.runs_dir)), key=lambda r: str(r.path))
    for rec in records:
        runs.check_zip(rec.folder.model)  # a damaged zip: before any rollout
        safe_load.check_loadable(rec.folder.model)  # one only unpickling could load, too
    return [r for r in records if cfg.redo or r.final.get("heldout_episodes") != n]


def _update_final(folder: Path, keys: dict[str, Any]) -> None:
    """Add the held-out keys to ``folder/final.json``, every other key as it was."""
    run = RunFolder(folder)
    data = json.loads(run.final.read_text())
    data.update(keys)
    run.write_final(data)


def _run_env(folder: Path) -> dict[str, Any]:
    cfg = RunFolder(folder).read_config() or {}
    if "env" not in cfg:
        raise ConfigError(f"{RunFolder(folder).config} has no env section to evaluate the run in")
    return dict(cfg["env"])  # a saved run's own env, as it trained (any version of it)


def eval_heldout(cfg: EvalHeldoutConfig | DictConfig) -> tuple[Path, str, str | None]:
    """Evaluate and write as the module says; returns ``(out, plain table, MLflow run id)``.
    ``cfg``: the typed config, or the composed one (typed here, :func:`validate`)."""
    cfg = validate(cfg)
    out = Path(cfg.out) if cfg.out else default_out(Path("runs/eval_heldout"))
    check_output(out, "out", _FILES)
    held = heldout.heldout_seeds(cfg.train)
    evals = [cfg.train.eval_seed + j for j in range(cfg.train.eval_episodes)]
    launcher, threads = cfg.launcher, cfg.torch_threads
    rows: list[dict[str, Any]] = []
    todo = _todo(cfg, len(held))
    for i in range(0, len(todo), CHUNK):
        chunk = todo[i : i + CHUNK]
        calls = [
            (
                _run_env(r.path),
                str(r.folder.model.resolve()),
                algo_of(r.path),
                held,
                threads,
            )
            for r in chunk
        ]
        for rec, eps in zip(chunk, map_calls(episodes_call, calls, launcher), strict=True):
            keys = heldout.summary(eps)
            _update_final(rec.path, keys)
            run = str(rec.final.get("run_id") or rec.path.name)
            rows.append(
                {"label": rec.policy, "run": run, "seed": rec.seed, "sets": {"heldout": eps}}
            )
    env_cfg = as_dict(cfg.env)  # the calls are pickled: a plain dict
    names = controller_names(cfg.controller)
    calls = [(env_cfg, n, "reference", s, threads) for n in names for s in (held, evals)]
    results = map_calls(episodes_call, calls, launcher)
    for k, name in enumerate(names):
        sets = {"heldout": results[2 * k], "eval": results[2 * k + 1]}
        rows.append({"label": name, "run": "reference", "seed": "", "sets": sets})
    table = _table(rows)
    with atomic_folder(out, replaces=_FILES) as tmp:
        _write(tmp, cfg, rows, table, held, evals)
    return out, _plain(table), _log(cfg, out, rows)


def _rate(eps: list[dict[str, Any]]) -> str:
    if not eps:
        return ""
    k, n = sum(e["success"] for e in eps), len(eps)
    lo, hi = heldout.wilson(k, n)
    return f"{k}/{n} [{lo:.2f}, {hi:.2f}]"


def _table(rows: list[dict[str, Any]]) -> list[list[str]]:
    """Header + one row per run or reference."""
    head = ["policy", "run", "seed", "held-out starts", "evaluation starts", "mean time-to-insert"]
    out = [head]
    for r in rows:
        t = heldout.mean_time(r["sets"]["heldout"])
        out.append(
            [
                r["label"],
                r["run"],
                str(r["seed"]),
                _rate(r["sets"].get("heldout", [])),
                _rate(r["sets"].get("eval", [])),
                "" if math.isnan(t) else f"{t:.0f} steps (held-out)",
            ]
        )
    return out


def _plain(table: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    return "".join(
        "  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() + "\n" for r in table
    )


def _write(
    out: Path,
    cfg: EvalHeldoutConfig,
    rows: list[dict[str, Any]],
    table: list[list[str]],
    held: list[int],
    evals: list[int],
) -> None:
    with (out / TABLE_CSV).open("w", newline="") as f:
        csv.writer(f).writerows(table)
    md = [
        "# Held-out starts (docs/experiments.md)",
        "",
        f"Cells: successful insertions / episodes with the 95 % Wilson interval (deterministic "
        f"actions, offset 0). Held-out starts: reset seeds {held[0]}..{held[-1]}; evaluation "
        f"starts: {evals[0]}..{evals[-1]}. Time-to-insert: first step from which the distance "
        "stays below the success radius (inserted episodes only).",
        "",
        "| " + " | ".join(table[0]) + " |",
        "|" + " --- |" * len(table[0]),
        *["| " + " | ".join(r) + " |" for r in table[1:]],
    ]
    (out / TABLE_MD).write_text("\n".join(md) + "\n")
    with (out / EPISODES).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in rows:
            for name, eps in r["sets"].items():
                seeds = held if name == "heldout" else evals
                for j, (s, e) in enumerate(zip(seeds, eps, strict=True)):
                    t = e["time_to_insert"]
                    w.writerow(
                        [r["label"], r["run"], name, j, s, e["success"], e["distance"],
                         e["return"], "" if t is None else t, *e["start_gap"]]
                    )  # fmt: skip
    OmegaConf.save(OmegaConf.create(written_config(cfg)), out / runs.CONFIG)


def _log(cfg: EvalHeldoutConfig, out: Path, rows: list[dict[str, Any]]) -> str:
    """One MLflow run (experiment ``cfg.experiment``): a held-out success metric per row."""
    tracking.configure(cfg.tracking.uri, cfg.tracking.artifact_root)
    metrics = {}
    for r in rows:
        name = r["label"] if r["run"] == "reference" else f"{r['label']}_s{r['seed']}"
        for what, eps in r["sets"].items():
            metrics[f"{what}_success_rate_{name}"] = sum(e["success"] for e in eps) / len(eps)
    tags = {"cnfctl.out": str(out.resolve())}
    with tracking.started_run(cfg.experiment, f"eval-heldout-{out.name}", tags, {}) as rid:
        tracking.log_metrics(rid, metrics)
        tracking.log_artifact(rid, out)
    return rid

"""Generalization to untrained start positions: Table I (docs/experiments.md, "Table I").

:func:`eval_offsets` takes the composed ``conf/eval_offsets.yaml``: it picks the best finished
training run of each policy from the run folders below ``runs_dir`` (highest final
``eval_success_rate``, ties by ``eval_return``; or the runs named by ``runs``), and rolls each out
with deterministic (mean) actions from seeded starts displaced along z: episode ``j`` of the
cell (policy, direction ``s``, offset ``z``) starts from
``reset(seed=seed + j, options={"offset": s * z})`` and counts as a success if
``info["is_success"]`` holds at its last step. Displacements the arms cannot reach exactly
(beyond ``+0.05`` m up with the default environment) start best-effort (``env.start``), where
the IK lands, as the paper's +z column was measured; the cell shows the displacement reached
(``2/5 (peg +0.11)``). With ``env.start=exact`` they are ``n/a``. ``pool=true`` evaluates every
finished run of each policy and pools the episodes (with 95 % Wilson intervals).

Written into ``out`` (default ``runs/eval_offsets/<timestamp>/``): ``table.csv`` and ``table.md``
(rows policy x direction, columns offsets, cells ``successes/trials``), ``episodes.csv`` (one row
per episode: seed, success, final distance) and ``config.yaml``; and one MLflow run (experiment
``eval-offsets``) with tags naming the evaluated runs, a metric per reachable cell
(``success_p0.05_cnf_ti`` = success rate at +0.05 m, ``success_m0.05_cnf_ti`` at -0.05 m) and
the files as artifacts.

The cells' text: :mod:`cnfctl.experiments.evaluation.offsets_table`. Reference controllers
(``controller=[scripted,linear_best]``, conf/references.yaml) are rows like the policies' (run
``reference``); ``start_rule=relative`` lowers the socket's start by what the peg arm could not
reach (:func:`relative_options`); every episode's ``time_to_insert`` is in ``episodes.csv``.
"""

from __future__ import annotations

import csv
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from cnfctl import runs, tracking, trust
from cnfctl.config import to_flat_dict
from cnfctl.envs.factory import make_env
from cnfctl.errors import ConfigError, require
from cnfctl.experiments.evaluation.offsets_reuse import Reusable, reusable
from cnfctl.experiments.evaluation.offsets_table import (
    markdown_table,
    metric_name,
    plain_table,
    table_rows,
)
from cnfctl.experiments.evaluation.references import controller_names, load_reference
from cnfctl.experiments.launch.launchers import map_calls, validate_launcher
from cnfctl.learners import safe_load
from cnfctl.learners.heldout import rollout
from cnfctl.learners.registry import DEFAULT, algo_of, load_policy
from cnfctl.outputs import (
    EPISODES,
    TABLE_CSV,
    TABLE_MD,
    atomic_folder,
    check_output,
    default_out,
)
from cnfctl.runs import RunFolder, RunRecord, load_runs, record_id
from cnfctl.schema import as_dict, command_config
from cnfctl.schema.commands import EvalOffsetsConfig


@dataclass
class Cell:
    """One cell of the table: a policy, a signed displacement and its episodes (of one run, or
    pooled over several: ``run_ids``)."""

    label: str
    run_id: str
    direction: int
    offset: float
    successes: int | None  # None: the displacement is unreachable
    trials: int
    episodes: list[dict[str, Any]] = field(default_factory=list)  # see :func:`rollout`
    reason: str = ""
    run_ids: list[str] = field(default_factory=list)

    @property
    def final_distances(self) -> list[float]:
        return [e["distance"] for e in self.episodes]

    @property
    def episode_successes(self) -> list[bool]:
        return [e["success"] for e in self.episodes]

    def reached(self) -> dict[str, float]:
        """Mean vertical start displacement actually reached by each arm that fell short of
        ``direction * offset`` by more than :data:`SHORT_BY` (best-effort starts)."""
        want = self.direction * self.offset
        out = {}
        for i, arm in enumerate(("socket", "peg")):
            dz = [e["start_dz"][i] for e in self.episodes]
            if dz and abs(float(np.mean(dz)) - want) > SHORT_BY:
                out[arm] = float(np.mean(dz))
        return out


@dataclass
class EvalResult:
    """What :func:`eval_offsets` measured and wrote."""

    out: Path
    cells: list[Cell]
    runs: dict[str, str]  # row label -> evaluated training run id
    table: str  # the plain-text table that is printed
    mlflow_run_id: str | None = None


#: A start that misses its displacement by more than this [m] is marked in the table.
SHORT_BY = 0.005
# ``start_rule`` values: START_RULES of cnfctl.schema.commands (both start targets displaced,
# the paper's; or the socket's lowered by what the peg arm could not reach: docs/experiments.md).

# ----------------------------------------------------------------------------- validation


def run_ids(value: Any) -> list[str] | None:
    """``runs`` as a list of ids (None = best per policy); accepts a list or ``"ID,ID"``."""
    if value is None:
        return None
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value)
    if isinstance(value, str):
        items = [s.strip() for s in value.split(",")]
    elif isinstance(value, list | tuple):
        items = [str(s).strip() for s in value]
    else:
        items = [str(value)]
    require(
        bool(items) and all(items),
        f"runs={value!r} must be null (best run per policy) or run ids, e.g. runs=ID1,ID2",
    )
    return items


def validate(cfg: EvalOffsetsConfig | DictConfig) -> EvalOffsetsConfig:
    """The typed config of ``conf/eval_offsets.yaml`` (its schema checks every key:
    :class:`~cnfctl.schema.commands.EvalOffsetsConfig`), then what needs more than the config:
    the run ids, the reference controllers, the launcher on this machine; a one-line
    ConfigError at the first problem."""
    if not isinstance(cfg, EvalOffsetsConfig):
        cfg = command_config(cfg)
    else:
        cfg.check()
    trust.apply(cfg.trust)
    run_ids(cfg.runs)
    refs = controller_names(cfg.controller)  # an unknown name: one line
    require(
        cfg.learned or bool(refs),
        "learned=false needs reference controllers, e.g. controller=[scripted,linear_best]",
    )
    validate_launcher(cfg.launcher)
    return cfg


# ----------------------------------------------------------------------------- run selection


def finished_runs(runs_dir: Path) -> list[RunRecord]:
    """Finished run folders (``final.json``, ``model.zip``) below ``runs_dir``, one per run id."""
    empty = f"no finished training runs in {runs_dir} — run `cnfctl train` first"
    if not runs_dir.is_dir():
        raise ConfigError(empty)
    try:
        records = load_runs(runs_dir)
    except ConfigError as exc:
        if "no finished training runs" in str(exc):
            raise ConfigError(empty) from None
        raise
    seen: dict[str, RunRecord] = {}
    for rec in records:
        if rec.folder.has_model():
            seen.setdefault(record_id(rec), rec)
    if not seen:
        raise ConfigError(empty)
    return list(seen.values())


def _score(rec: RunRecord) -> tuple[float, float]:
    def num(key: str) -> float:
        v = rec.final.get(key)
        return float(v) if v is not None and math.isfinite(float(v)) else -math.inf

    return num("eval_success_rate"), num("eval_return")


def best_per_policy(records: list[RunRecord]) -> dict[str, RunRecord]:
    """The best run of each policy: highest final eval success rate, ties by eval return.

    Remaining ties go to the smallest run id (so the choice does not depend on folder order).
    """
    best: dict[str, RunRecord] = {}
    for rec in sorted(records, key=record_id):
        cur = best.get(rec.policy)
        if cur is None or _score(rec) > _score(cur):
            best[rec.policy] = rec
    return dict(sorted(best.items()))


def select_runs(cfg: EvalOffsetsConfig) -> dict[str, RunRecord]:
    """Row label -> run folder of the runs to evaluate (labels are the policy names)."""
    runs_dir = Path(str(cfg.runs_dir))
    records = finished_runs(runs_dir)
    ids = run_ids(cfg.runs)
    if ids is None:
        return best_per_policy(records)
    by_id = {record_id(r): r for r in records}
    chosen: list[RunRecord] = []
    for rid in ids:
        if rid not in by_id:
            known = ", ".join(sorted(by_id)[:5]) + (", ..." if len(by_id) > 5 else "")
            raise ConfigError(
                f"no finished run '{rid}' in {runs_dir} — finished runs: {known} "
                "(or runs=null for the best run per policy)"
            )
        if by_id[rid] not in chosen:
            chosen.append(by_id[rid])
    policies = [r.policy for r in chosen]
    return {
        (r.policy if policies.count(r.policy) == 1 else f"{r.policy}-{record_id(r)[:8]}"): r
        for r in chosen
    }


# ----------------------------------------------------------------------------- rollouts


def load_source(source: str, algo: str) -> Any:
    """What a cell rolls out: the reference controller ``source`` (``algo="reference"``,
    conf/references.yaml) or the trained model in the zip ``source``."""
    return load_reference(source) if algo == "reference" else load_policy(Path(source), algo)


def relative_options(env: Any, seed: int, offset: float) -> dict[str, Any]:
    """``start_rule=relative``: where the peg arm falls short of ``offset`` (best-effort start),
    the socket target is lowered by the same amount, so that the peg starts where training put
    it relative to the socket ({} where the peg reaches its target)."""
    _, info = env.reset(seed=seed, options={"offset": offset})
    peg_dz = float(info["start_dz"][1])
    return {"socket_offset": peg_dz} if offset - peg_dz > SHORT_BY else {}


def eval_cell(
    env_cfg: dict,
    model_zip: str,
    offset: float,
    seed: int,
    trials: int,
    torch_threads: int = 1,
    algo: str = DEFAULT,
    start_rule: str = "paper",
) -> list[dict[str, Any]]:
    """One cell of the table as a plain picklable call (any launcher runs it): episodes
    ``j = 0..trials-1`` of ``model_zip`` (or the reference named so, ``algo="reference"``) from
    ``reset(seed=seed + j, options={"offset": offset})`` in a fresh environment built from
    ``env_cfg`` (``start_rule="relative"``: :func:`relative_options` too); one
    :func:`~cnfctl.learners.heldout.rollout` result each."""
    import torch

    torch.set_num_threads(int(torch_threads))
    model = load_source(model_zip, algo)
    env = make_env(env_cfg)
    try:
        return [
            rollout(
                model,
                env,
                seed + j,
                offset,
                options=relative_options(env, seed + j, offset) if start_rule == "relative" else {},
            )
            for j in range(trials)
        ]
    finally:
        env.close()


def unreachable_reason(env: Any, offset: float, seed: int) -> str:
    """'' if the arms can start at vertical displacement ``offset``, else the reason."""
    try:
        env.reset(seed=seed, options={"offset": offset})
    except ConfigError as exc:
        return str(exc).splitlines()[0]
    return ""


# ----------------------------------------------------------------------------- table


# ----------------------------------------------------------------------------- the command


_TABLE_FILES = (TABLE_CSV, TABLE_MD, EPISODES, runs.CONFIG)  # what eval-offsets writes
#: The columns of ``episodes.csv`` (eval-offsets and play).
EPISODE_COLUMNS = [
    "policy", "run", "direction", "offset", "episode", "seed", "is_success", "final_distance",
    "return", "start_dz_socket", "start_dz_peg", "start_gap_x", "start_gap_y", "start_gap_z",
    "time_to_insert",
]  # fmt: skip


def episode_row(
    label: str, run: str, direction: int, offset: float, j: int, seed: int, ep: dict[str, Any]
) -> list[Any]:
    """One row of ``episodes.csv`` (:data:`EPISODE_COLUMNS`)."""
    return [
        label,
        run,
        direction,
        offset,
        j,
        seed,
        ep["success"],
        ep["distance"],
        ep["return"],
        *ep["start_dz"],
        *ep["start_gap"],
        "" if ep.get("time_to_insert") is None else ep["time_to_insert"],
    ]


def _write_tables(
    out: Path,
    cfg: EvalOffsetsConfig,
    cells: list[Cell],
    rows: list[list[str]],
    trials: int,
    seed: int,
) -> None:
    """``table.csv``, ``table.md``, ``episodes.csv`` (one row per episode) and ``config.yaml``."""
    with (out / TABLE_CSV).open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    md = markdown_table(rows, trials, bool(cfg.pool), str(cfg.env.start))
    if cfg.start_rule == "relative":
        md += (
            "\nStart rule `relative`: where the peg arm falls short of its displaced start "
            "target, the socket target is lowered by the same amount (docs/experiments.md).\n"
        )
    refs = controller_names(cfg.controller)
    if refs:
        md += (
            f"\nRows {', '.join(refs)}: reference controllers (conf/references.yaml), "
            f"hand-written, not learned; horizon {cfg.env.horizon} steps.\n"
        )
    (out / TABLE_MD).write_text(md)
    with (out / EPISODES).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EPISODE_COLUMNS)
        for c in cells:
            for k, ep in enumerate(c.episodes):
                run, j = c.run_ids[k // trials], k % trials
                w.writerow(episode_row(c.label, run, c.direction, c.offset, j, seed + j, ep))
    OmegaConf.save(OmegaConf.create(written_config(cfg)), out / runs.CONFIG)


#: What a row rolls out: ``(id, model zip or reference name, algo)`` per evaluated run.
Source = tuple[str, str, str]


def _evaluated(cfg: EvalOffsetsConfig) -> dict[str, list[RunRecord]]:
    """Row label -> the runs evaluated for it: the chosen run, or with ``pool`` every finished
    run of the policy (none with ``learned=false``)."""
    if not cfg.learned:
        return {}
    chosen = select_runs(cfg)
    if not cfg.pool:
        return {label: [rec] for label, rec in chosen.items()}
    if run_ids(cfg.runs) is not None:
        return pooled_by_policy(list(chosen.values()))
    return pooled_by_policy(finished_runs(Path(str(cfg.runs_dir))))


def pooled_by_policy(records: list[RunRecord]) -> dict[str, list[RunRecord]]:
    """``pool=true``: policy -> its runs among ``records`` (every finished run of ``runs_dir``,
    or the runs named by ``runs``), in run-id order; one row per policy.

    >>> from pathlib import Path
    >>> rec = lambda rid, policy: RunRecord(Path(rid), policy, 0, {}, {"run_id": rid})
    >>> out = pooled_by_policy([rec("b", "nn"), rec("c", "cnf_ti"), rec("a", "nn")])
    >>> {k: [record_id(r) for r in v] for k, v in out.items()}
    {'nn': ['a', 'b'], 'cnf_ti': ['c']}
    """
    policies = dict.fromkeys(r.policy for r in records)
    return {p: sorted((r for r in records if r.policy == p), key=record_id) for p in policies}


def _sources(
    cfg: EvalOffsetsConfig, evaluated: dict[str, list[RunRecord]]
) -> dict[str, list[Source]]:
    """Row label -> its :data:`Source` s: the evaluated runs, then the reference controllers
    (``controller``; run id ``reference``)."""
    out = {
        label: [(record_id(r), str(r.folder.model.resolve()), algo_of(r.path)) for r in recs]
        for label, recs in evaluated.items()
    }
    for name in controller_names(cfg.controller):
        out[name] = [("reference", name, "reference")]
    return out


def _check_models(evaluated: dict[str, list[RunRecord]]) -> None:
    """Every model to evaluate is a whole zip that loads without unpickling (one-line error
    naming a damaged one, or refusing one only unpickling could load)."""
    for path in {r.path for recs in evaluated.values() for r in recs}:
        runs.check_zip(RunFolder(path).model)
        safe_load.check_loadable(RunFolder(path).model)


def _unreachable(cfg: EvalOffsetsConfig, env_cfg: dict) -> dict[tuple[int, float], str]:
    """(direction, offset) -> why the arms cannot start there ('' where they can)."""
    env = make_env(env_cfg)
    try:
        return {
            (d, float(o)): unreachable_reason(env, d * float(o), int(cfg.seed))
            for d in cfg.directions
            for o in cfg.offsets
        }
    finally:
        env.close()


def eval_offsets(cfg: EvalOffsetsConfig | DictConfig) -> EvalResult:
    """Evaluate the chosen runs and reference controllers on every (direction, offset) cell;
    write and log the table.

    The reachable cells run through the launcher ``cfg.launcher``
    (:func:`cnfctl.experiments.launch.launchers.map_calls`: serial in this process, local worker
    processes, or submitit), one :func:`eval_cell` per run and cell; pooled cells add the
    episodes of all runs of the policy. ``cfg``: the typed config, or the composed one (typed
    here, :func:`validate`).
    """
    cfg = validate(cfg)
    out = Path(cfg.out) if cfg.out else default_out(Path("runs/eval_offsets"))
    check_output(out, "out", _TABLE_FILES)  # before any work
    evaluated = _evaluated(cfg)  # empty store / unknown run id: before any work
    _check_models(evaluated)  # a damaged model.zip: before any rollout
    sources = _sources(cfg, evaluated)
    offsets = [float(o) for o in cfg.offsets]
    trials, seed = cfg.trials, cfg.seed
    env_cfg = as_dict(cfg.env)  # the cells' calls are pickled: a plain dict
    why = _unreachable(cfg, env_cfg)
    cells = [
        Cell(label, srcs[0][0], int(d), o, None, trials * len(srcs), reason=why[d, o],
             run_ids=[s[0] for s in srcs])
        for label, srcs in sources.items()
        for d in cfg.directions
        for o in offsets
    ]  # fmt: skip
    todo = [(c, src) for c in cells if not c.reason for src in sources[c.label]]
    earlier = _reusable(cfg, trials)  # references are never in it
    got = [earlier.get((src[0], c.direction, c.offset)) for c, src in todo]
    fresh = [i for i, eps in enumerate(got) if eps is None]
    threads, rule = cfg.torch_threads, cfg.start_rule
    args = [
        (env_cfg, zip_, c.direction * c.offset, seed, trials, threads, algo, rule)
        for c, (_, zip_, algo) in (todo[i] for i in fresh)
    ]
    for i, eps in zip(fresh, map_calls(eval_cell, args, cfg.launcher), strict=True):
        got[i] = eps
    for (cell, _), eps in zip(todo, got, strict=True):
        cell.episodes.extend(eps)
    for cell in cells:
        if not cell.reason:
            cell.successes = sum(cell.episode_successes)
    rows = table_rows(cells, offsets, cfg.pool)
    # complete tables or none; an earlier table in ``out`` is replaced, anything else refused
    with atomic_folder(out, replaces=_TABLE_FILES) as tmp:
        _write_tables(tmp, cfg, cells, rows, trials, seed)
    labels = {label: ",".join(s[0] for s in srcs) for label, srcs in sources.items()}
    result = EvalResult(out, cells, labels, plain_table(rows))
    result.mlflow_run_id = _log(cfg, result)
    return result


def _reusable(cfg: EvalOffsetsConfig, trials: int) -> Reusable:
    """With ``reuse``, the complete cells of learned runs in the table already at ``out``
    (:mod:`cnfctl.experiments.evaluation.offsets_reuse`); reported on stderr."""
    if not (cfg.reuse and cfg.out):
        return {}
    earlier = reusable(Path(cfg.out), written_config(cfg), trials)
    if earlier:
        print(f"eval-offsets: {len(earlier)} cells of runs taken from {cfg.out}", file=sys.stderr)
    return earlier


def _log(cfg: EvalOffsetsConfig, result: EvalResult) -> str:
    """The tracked run of a table (experiment ``eval-offsets``): tags naming the evaluated runs,
    a metric per reachable cell, the config as params, the files as artifacts."""
    tracking.configure(cfg.tracking.uri, cfg.tracking.artifact_root)
    tags = {
        "cnfctl.evaluated_runs": ",".join(result.runs.values()),
        "cnfctl.out": str(result.out.resolve()),
        **{f"cnfctl.evaluated.{label}": rid for label, rid in result.runs.items()},
    }
    params = {k: v for k, v in to_flat_dict(as_dict(cfg)).items() if not k.startswith("tracking.")}
    metrics = {
        metric_name(c.label, c.direction, c.offset): c.successes / c.trials
        for c in result.cells
        if c.successes is not None
    }
    metrics.update(
        {
            metric_name(c.label, c.direction, c.offset, f"start_dz_{arm}"): dz
            for c in result.cells
            if c.successes is not None
            for arm, dz in c.reached().items()
        }
    )
    name = f"eval-offsets-{result.out.name}"
    with tracking.started_run(cfg.experiment, name, tags, params) as rid:
        tracking.log_metrics(rid, metrics)
        tracking.log_artifact(rid, result.out)
    return rid


def written_config(cfg: Any) -> dict[str, Any]:
    """The ``config.yaml`` an evaluation writes: its config (typed settings) without the
    machine's keys (``tracking``, ``launcher``), folders relative to the working directory
    when inside it."""
    data = as_dict(cfg)
    for key in ("tracking", "launcher"):
        data.pop(key, None)
    for key in ("runs_dir", "out"):
        if data.get(key):
            data[key] = runs.shown_path(Path(str(data[key])))
    return data

"""What ``cnfctl tune`` writes: the tuned config, ``summary.md`` and ``importance.png``.

The best trial's settings (with the tunable keys the command line set for every trial) become
``conf/tuned/<study>.yaml`` (or ``tune.write_to``), a ``# @package _global_`` config that
``cnfctl train tuned=<study>`` composes on top of the policy's defaults. ``summary.md`` holds
the counts, the best value and settings, the top trials and Optuna's parameter importances
(fANOVA), plotted as ``importance.png``; all go to ``<tune.out>/<study>/`` and are logged to the
study's parent run. Paths are written relative to the working directory when they are inside it.
"""

from __future__ import annotations

import datetime
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cnfctl import runs, tracking
from cnfctl.config import CONF_DIR
from cnfctl.errors import first_line
from cnfctl.experiments.tune.space import FIXED, TUNABLE, Setup
from cnfctl.schema import as_dict

__all__ = [
    "TuneResult",
    "counted",
    "finish",
    "param_importances",
    "short",
    "summary",
    "write_tuned",
]


@dataclass
class TuneResult:
    """What one ``cnfctl tune`` did: trials run and done, the best value, what it wrote."""

    study: str
    parent_run_id: str
    ran: int
    done: int
    best_value: float | None
    tuned: Path | None
    summary: str
    out: Path
    stopped: bool = False


def counted(study: Any) -> int:
    """Trials that count toward ``tune.trials``: COMPLETE and PRUNED."""
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def short(v: Any) -> str:
    """A value as the summary shows it (floats to 3 significant digits)."""
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def finish(study: Any, setup: Setup, parent_id: str, ran: int, stopped: bool) -> TuneResult:
    """Write the tuned config, summary.md and importance.png; log them to the parent run."""
    from optuna.trial import TrialState

    name = str(setup.tune.study)
    out = Path(setup.tune.out) / name
    out.mkdir(parents=True, exist_ok=True)
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    best = max(complete, key=lambda t: t.value) if complete else None
    tuned = None
    if best is not None:
        dest = setup.tune.write_to or CONF_DIR / "tuned" / f"{name}.yaml"
        tuned = write_tuned(Path(str(dest)), best, setup, study)
        (out / "tuned.yaml").write_text(tuned.read_text())
    importances, note = param_importances(study)
    if importances:
        plot_importances(importances, out / "importance.png", name)
    text = summary(study, setup, best, importances, note, tuned)
    (out / "summary.md").write_text(text)
    for f in ("summary.md", "importance.png", "tuned.yaml"):
        tracking.log_artifact(parent_id, out / f)
    if best is not None:
        tracking.log_metrics(parent_id, {"best_value": float(best.value)})
        tracking.set_tags(parent_id, {"tune.best_trial": best.number})
    tracking.log_metrics(parent_id, {"trials_done": counted(study)})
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

    cfg = OmegaConf.create(as_dict(setup.cfg))
    out: dict[str, Any] = {}
    for ov in setup.overrides:
        key = ov.split("=", 1)[0].lstrip("+~")
        if "." in key and key.split(".")[0] in TUNABLE and key not in FIXED:
            value = OmegaConf.select(cfg, key, default=None)
            out[key] = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
    return out


def how_to_use(dest: Path) -> str:
    """How ``cnfctl train`` composes the tuned config ``dest``: ``tuned=<stem>`` reads only
    ``conf/tuned/``, so a file written elsewhere (``tune.write_to``) is copied there first.

    >>> how_to_use(CONF_DIR / "tuned" / "cnf_ti.yaml")
    'cnfctl train tuned=cnf_ti'
    >>> how_to_use(Path("elsewhere/best.yaml"))
    'copy it to conf/tuned/best.yaml, then: cnfctl train tuned=best'
    """
    if Path(dest).resolve().parent == (CONF_DIR / "tuned").resolve():
        return f"cnfctl train tuned={Path(dest).stem}"
    return f"copy it to conf/tuned/{Path(dest).name}, then: cnfctl train tuned={Path(dest).stem}"


def write_tuned(dest: Path, best: Any, setup: Setup, study: Any) -> Path:
    """Write the best trial's settings as a ``# @package _global_`` config (atomically)."""
    from omegaconf import OmegaConf

    values = {**base_settings(setup), **{p.key: p.decode(best.params[p.key]) for p in setup.space}}
    policy = setup.cfg.policy.name
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    header = [
        "# @package _global_",
        f"# Written by `cnfctl tune` (study '{setup.tune.study}', {_shown(setup.storage)}).",
        f"# {counted(study)} trials (COMPLETE + PRUNED) of {setup.tune.budget} env steps "
        f"({setup.epochs} epoch(s)) each; best: trial {best.number}, value {best.value:.6g}",
        "# (mean training success rate over the last "
        f"{setup.tune.objective_epochs} epochs + {setup.tune.return_weight} x return).",
        f"# {stamp}, commit {runs.git_commit()}. Use: {how_to_use(dest)}",
    ]
    learner = setup.cfg.algo.name  # a tuned setting names its learner and policy
    body = {
        "defaults": [{"override /algo": learner}, {"override /policy": policy}],
        **_nested(values),
    }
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
        return {}, f"parameter importances unavailable: {first_line(exc)}"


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
        f"# Study {t.study}",
        "",
        f"- trials: {counted(study)}/{t.trials} done ({counts or 'none'})",
        f"- budget: {t.budget} env steps per trial ({setup.epochs} epochs), seed {setup.cfg.seed}",
        f"- objective: mean training success rate over the last {t.objective_epochs} epochs"
        f" + {t.return_weight} x mean return (maximized)",
        f"- search space: {_shown(setup.space_file)}; storage: {_shown(setup.storage)}",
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
            lines += ["", f"Written to `{_shown(tuned)}`; use: {how_to_use(tuned)}."]
    lines += ["", f"## Top {t.top} trials", "", *_top_table(study, setup)]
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
    for t in top[: setup.tune.top]:
        a = t.user_attrs
        cells = [
            str(t.number),
            t.state.name,
            "-" if t.value is None else f"{t.value:.6g}",
            *[_cell(a.get(k), f) for k, f in _COLUMNS],
            *[short(p.decode(t.params[p.key])) for p in setup.space],
        ]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def _shown(path: Path | str) -> str:
    """A path (or a ``sqlite:///`` URL) as written into the outputs: relative to the working
    directory when inside it, so that committed summaries name no machine's folders."""
    text = str(path)
    scheme = "sqlite:///" if text.startswith("sqlite:///") else ""
    return scheme + runs.shown_path(Path(text[len(scheme) :]))

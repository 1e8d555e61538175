"""Run folders of `cnfctl train`: one owner of their files (:class:`RunFolder`), the reader of a
finished run (:class:`RunRecord`), learning-curve CSV, checkpoints, provenance.

A run folder ``<train.out>/<experiment>/<run_id>/`` is self-describing::

    config.yaml          the resolved config of the run (what `train_one` was given)
    command.txt          the command line that created it (and every `--resume` after it)
    metrics.csv          one row per epoch (epoch, env_steps, return_mean, ..., eval columns)
    final.json           eval_success_rate, eval_return, env_steps, wall_clock_s, seed, policy, ...
    model.zip            the final model (the learner's ``load``, cnfctl.learners.registry)
    checkpoints/epoch_0005/{model.zip, state.json, rng.json, metrics.csv}
    learning_curve.png   training and evaluation curves of a finished run
    rollout.gif          one deterministic episode of the final model (``train.gif``)
    error.txt            the traceback, if the run FAILED
    .lock                held by the process resuming the run (one resume at a time)

Every one of these names is written here only (tests/test_structure.py checks it): code elsewhere
asks a :class:`RunFolder` for the file. A checkpoint folder is written under a temporary name and
renamed when complete, so the last checkpoint (:func:`last_checkpoint`) is always a whole one,
even after a SIGKILL.

>>> folder = RunFolder(Path("runs/train/train/abc"))
>>> folder.final.name, folder.checkpoints.name, folder.finished()
('final.json', 'checkpoints', False)
"""

from __future__ import annotations

import contextlib
import csv
import importlib.metadata
import json
import math
import os
import pickle
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl.errors import ConfigError, first_line
from cnfctl.trust import Untrusted, refusal, trusted

#: Packages whose versions are recorded with every run.
VERSIONED = (
    "cnfctl",
    "torch",
    "stable-baselines3",
    "gymnasium",
    "pybullet",
    "numpy",
    "numba",
    "mlflow",
)

#: Metric columns whose values depend on the machine's speed, not on the seed.
TIMING_COLUMNS = ("env_steps_per_s", "wall_clock_s", "rollout_s", "update_s")


def run_dir(cfg: dict[str, Any], run_id: str) -> Path:
    """``<train.out>/<experiment>/<run_id>`` of a resolved config."""
    return Path(cfg["train"]["out"]) / str(cfg["experiment"]) / run_id


# ----------------------------------------------------------------------------- the run folder

#: The files of a run folder (module doc) and of a checkpoint folder; outputs of other commands
#: (eval-offsets, play, the demos) keep their resolved config as ``CONFIG`` too.
CONFIG = "config.yaml"
COMMAND = "command.txt"
METRICS = "metrics.csv"
FINAL = "final.json"
MODEL = "model.zip"
CHECKPOINTS = "checkpoints"
STATE = "state.json"
RNG = "rng.json"
#: The RNG states of a checkpoint written before they were JSON (a pickle: trust=true).
RNG_PICKLE = "rng.pkl"
CURVE = "learning_curve.png"
GIF = "rollout.gif"
ERROR = "error.txt"
LOCK = ".lock"
#: An exported run replayed on the 20 evaluation starts (play's ``episodes.csv``, committed beside
#: it: results/README.md, "Where each entry still fails").
REPLAY = "replay_episodes.csv"
#: What an exported run folder (``cnfctl report --export``, results/) copies.
EXPORTED = (CONFIG, METRICS, FINAL, COMMAND, MODEL)


class _File:
    """A file of a run folder as an attribute: ``folder.final`` is ``folder.path / FINAL``."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, folder: RunFolder | None, owner: type | None = None) -> Any:
        return self if folder is None else folder.path / self.name


class RunFolder:
    """The files of one run folder (module doc): their paths, and reading and writing them."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    config = _File(CONFIG)
    command = _File(COMMAND)
    metrics = _File(METRICS)
    final = _File(FINAL)
    model = _File(MODEL)
    checkpoints = _File(CHECKPOINTS)
    curve = _File(CURVE)
    gif = _File(GIF)
    error = _File(ERROR)

    @classmethod
    def resolve(cls, ref: str, runs_dir: Path | str) -> RunFolder | None:
        """The run folder ``ref`` names (for every command that takes a run): ``ref`` if it is a
        folder, else below ``runs_dir`` the folder ``<experiment>/<ref>`` (as ``cnfctl train``
        writes them), else a finished run whose :func:`record_id` is ``ref`` (an exported
        ``<entry>/seed<k>``). None if none; each command says in its words what is missing.

        >>> RunFolder.resolve("0123abcd", "no/such/runs") is None
        True
        """
        path, root = Path(ref), Path(runs_dir)
        if path.is_dir():
            return cls(path)
        if path.exists() or "/" in ref or not root.is_dir():
            return None
        named = sorted(p / ref for p in root.iterdir() if (p / ref).is_dir())
        if named:
            return cls(named[0])
        for folder in finished_folders(root):
            with contextlib.suppress(ConfigError):  # a damaged run is not the one looked up
                if _run_id(read_final(folder / FINAL), folder) == ref:
                    return cls(folder)
        return None

    def finished(self) -> bool:
        """Does the folder hold a finished run (``final.json``)?"""
        return self.final.is_file()

    def has_model(self) -> bool:
        return self.model.is_file()

    @contextlib.contextmanager
    def held(self, run_id: str) -> Iterator[None]:
        """Hold the folder's ``.lock`` while the block runs (a resume of run ``run_id``); a
        one-line :class:`ConfigError` if another process holds it."""
        from filelock import FileLock, Timeout

        lock = FileLock(self.path / LOCK, timeout=0)
        try:
            lock.acquire()
        except Timeout:
            raise ConfigError(
                f"run '{run_id}' is being resumed by another process (it holds "
                f"{self.path / LOCK}); wait for it to end"
            ) from None
        try:
            yield
        finally:
            lock.release()

    def create(self, cfg: Mapping[str, Any], command: str | None = None) -> None:
        """The folder with ``config.yaml`` (kept if there is one: a resumed run's) and, given
        ``command``, ``command.txt`` holding it."""
        self.path.mkdir(parents=True, exist_ok=True)
        if not self.config.exists():
            write_yaml(self.config, cfg)
        if command is not None:
            self.command.write_text(command + "\n")

    def append_command(self, command: str) -> None:
        """One more line of ``command.txt`` (a ``--resume``)."""
        with self.command.open("a") as f:
            f.write(command + "\n")

    def read_command(self) -> str:
        """``command.txt`` (stripped), '' if there is none."""
        return self.command.read_text().strip() if self.command.is_file() else ""

    def read_config(self) -> dict[str, Any] | None:
        """``config.yaml`` as a dict (None if missing or damaged)."""
        return read_yaml(self.config)

    def write_metrics(self, rows: Sequence[dict[str, Any]]) -> None:
        write_metrics_csv(self.metrics, rows)

    def read_final(self) -> dict[str, Any]:
        return read_final(self.final)

    def write_final(self, data: dict[str, Any]) -> None:
        write_json(self.final, data)

    def write_error(self, text: str) -> bool:
        """``error.txt`` (a failed run's traceback); if it cannot be written whole (the disk is
        full), no file rather than an empty or truncated one. True if written."""
        try:
            self.error.write_text(text)
        except OSError:
            with contextlib.suppress(OSError):
                self.error.unlink()
            return False
        return True

    def algo(self) -> str | None:
        """``algo.name`` of the run: ``final.json``'s ``algo``, else ``config.yaml``'s; None if
        neither says (a run from before the learner was recorded)."""
        if self.finished():
            name = self.read_final().get("algo")
            if name:
                return str(name)
        cfg = self.read_config() or {}
        name = (cfg.get("algo") or {}).get("name")
        return str(name) if name else None

    def save_checkpoint(
        self,
        epoch: int,
        model: Any,
        state: dict[str, Any],
        rng: dict[str, Any],
        rows: Sequence[dict[str, Any]],
    ) -> Path:
        """``checkpoints/epoch_XXXX/`` (:func:`save_checkpoint`) and ``metrics.csv`` of the
        folder: the checkpoint first."""
        path = save_checkpoint(self.checkpoints, epoch, model, state, rng, rows)
        self.write_metrics(rows)
        return path

    def last_checkpoint(self) -> Path | None:
        return last_checkpoint(self.checkpoints)

    def record(self) -> RunRecord:
        """The finished run (:class:`RunRecord`; needs ``metrics.csv`` and ``final.json``)."""
        if not self.finished():
            raise ConfigError(f"{self.path} is not a finished run folder (no {FINAL})")
        final = self.read_final()
        metrics = read_metrics(self.metrics)
        return RunRecord(self.path, str(final["policy"]), int(final["seed"]), metrics, final)


def checkpoint_model(checkpoint: Path) -> Path:
    """The ``model.zip`` of a checkpoint folder."""
    return checkpoint / MODEL


@dataclass
class RunRecord:
    """One finished training run: its folder, policy, seed, per-epoch metrics (columns of
    floats) and final evaluation."""

    path: Path
    policy: str
    seed: int
    metrics: dict[str, np.ndarray]
    final: dict

    def column(self, name: str) -> np.ndarray:
        return self.metrics.get(name, np.full(len(self.metrics["epoch"]), np.nan))

    @property
    def folder(self) -> RunFolder:
        return RunFolder(self.path)


def record_id(rec: RunRecord) -> str:
    """The training run id of a finished run (``final.json``'s ``run_id``, else its folder's)."""
    return _run_id(rec.final, rec.path)


def _run_id(final: Mapping[str, Any], folder: Path) -> str:
    return str(final.get("run_id") or folder.name)


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """``metrics.csv`` as columns of floats (empty cells become NaN)."""
    try:
        with path.open() as fh:
            rows = list(csv.DictReader(fh))
        if not rows:
            raise ConfigError(f"{path} has no epochs yet")
        return {
            k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
            for k in rows[0]
        }
    except (OSError, ValueError, TypeError, csv.Error) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{path} is damaged ({type(exc).__name__}: {first_line(exc)})") from None


def read_final(path: Path) -> dict:
    """A run's ``final.json``; a damaged one (not JSON, not an object, no policy or seed) is a
    one-line :class:`ConfigError` naming it."""
    try:
        final = json.loads(path.read_text())
        if not isinstance(final, dict):
            raise ValueError("not a JSON object")
        str(final["policy"]), int(final["seed"])
    except (OSError, ValueError, TypeError, KeyError) as exc:
        why = f"no {exc}" if isinstance(exc, KeyError) else first_line(exc)
        raise ConfigError(f"{path} is damaged ({type(exc).__name__}: {why})") from None
    return final


def load_run(folder: Path) -> RunRecord:
    """Read one run folder (needs ``metrics.csv`` and ``final.json``)."""
    return RunFolder(folder).record()


def finished_folders(root: Path) -> list[Path]:
    """The finished run folders below ``root`` (those holding ``final.json``), sorted."""
    return [p.parent for p in sorted(Path(root).rglob(FINAL))]


def load_runs(root: Path) -> list[RunRecord]:
    """Every finished run folder below ``root``, sorted by policy and seed."""
    if not root.is_dir():
        raise ConfigError(f"no run folders: {root} does not exist")
    records = [load_run(p) for p in finished_folders(root)]
    if not records:
        raise ConfigError(f"no finished training runs below {root} — run `cnfctl train` first")
    return sorted(records, key=lambda r: (r.policy, r.seed))


def write_yaml(path: Path, data: Mapping[str, Any]) -> None:
    """``data`` (plain or OmegaConf) as YAML at ``path``."""
    from omegaconf import OmegaConf

    Path(path).write_text(OmegaConf.to_yaml(OmegaConf.create(data)))


def write_metrics_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Write epoch rows (dicts) as CSV; columns in first-seen order, missing cells empty."""
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k)) for k in columns})
    os.replace(tmp, path)


def _cell(value: Any) -> Any:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return value


def read_metrics_csv(path: Path) -> list[dict[str, Any]]:
    """Read a metrics CSV: ``epoch``/``env_steps`` and every cell written as an integer (``8``)
    int, other cells float (``8.0``), empty cells absent — so that rows restored from a
    checkpoint are written again exactly as they were."""
    rows = []
    with Path(path).open(newline="") as f:
        for raw in csv.DictReader(f):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if v == "" or v is None:
                    continue
                row[k] = int(v) if k in ("epoch", "env_steps") or _INTEGER.match(v) else float(v)
            rows.append(row)
    return rows


_INTEGER = re.compile(r"^[+-]?\d+$")


def read_yaml(path: Path) -> dict[str, Any] | None:
    """A YAML file (e.g. a run's ``config.yaml``) as a dict; None if missing or not a mapping."""
    from omegaconf import OmegaConf

    try:
        data = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except Exception:  # noqa: BLE001 - a broken folder is not ours to judge
        return None
    return data if isinstance(data, dict) else None


def write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def checkpoint_name(epoch: int) -> str:
    return f"epoch_{epoch:04d}"


def save_checkpoint(
    folder: Path,
    epoch: int,
    model: Any,
    state: dict[str, Any],
    rng: dict[str, Any],
    rows: Sequence[dict[str, Any]],
) -> Path:
    """Write ``folder/epoch_XXXX/`` atomically (temp folder, then rename); return its path."""
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / checkpoint_name(epoch)
    for partial in folder.glob(".tmp-epoch_*"):  # left by a write that failed (disk full, kill)
        shutil.rmtree(partial, ignore_errors=True)
    tmp = folder / f".tmp-{checkpoint_name(epoch)}-{os.getpid()}"
    tmp.mkdir()
    try:
        model.save(tmp / MODEL)
        write_json(tmp / RNG, rng)
        write_metrics_csv(tmp / METRICS, rows)
        write_json(tmp / STATE, {**state, "epoch": epoch})
    except BaseException:  # nothing half-written stays: the last complete checkpoint is kept
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():  # a resumed run re-reaching an epoch whose checkpoint survived
        shutil.rmtree(final)
    os.rename(tmp, final)
    return final


def failure_message(exc: BaseException, folder: Path) -> str:
    r"""One line saying why a run failed (tag ``cnfctl.error``, the sweep's summary); a full disk
    names the folder and what to do.

    >>> import errno
    >>> failure_message(OSError(errno.ENOSPC, "No space left on device"), Path("runs/train/x"))
    'no space left on device writing runs/train/x: free space, or train.out=... elsewhere'
    >>> failure_message(ValueError("bad\nmore"), Path("x"))
    'ValueError: bad'
    """
    import errno

    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"no space left on device writing {folder}: free space, or train.out=... elsewhere"
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}"


def checkpoints(folder: Path) -> list[Path]:
    """The complete checkpoints under ``folder``, the highest epoch first."""
    if not folder.is_dir():
        return []
    done = [p for p in folder.glob("epoch_*") if (p / STATE).is_file()]
    return sorted(done, key=lambda p: int(p.name.split("_")[1]), reverse=True)


def last_checkpoint(folder: Path) -> Path | None:
    """The complete checkpoint with the highest epoch under ``folder`` (None if there is none)."""
    done = checkpoints(folder)
    return done[0] if done else None


def load_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, Any], list[dict[str, Any]]]:
    """``(state, rng, rows)`` of a checkpoint folder; the model is :func:`checkpoint_model`.

    A damaged checkpoint (a file truncated or garbled, rows that do not match its epoch, a
    model.zip that fails its checks) raises :class:`ConfigError` naming the file.
    """
    try:
        state = json.loads((path / STATE).read_text())
        rng = read_rng(path)
        rows = read_metrics_csv(path / METRICS)
        epoch, steps = int(state["epoch"]), int(state["env_steps"])
    except Untrusted:
        raise
    except Exception as exc:  # noqa: BLE001 - any damage: which file and why, in one line
        raise ConfigError(
            f"checkpoint {path} is damaged ({type(exc).__name__}: {first_line(exc)})"
        ) from None
    if len(rows) != epoch or (rows and int(rows[-1]["env_steps"]) != steps):
        raise ConfigError(f"checkpoint {path} is damaged (metrics.csv does not end at its epoch)")
    check_zip(path / MODEL)
    return state, rng, rows


def read_rng(path: Path) -> dict[str, Any]:
    """The RNG states of checkpoint folder ``path`` (``rng.json``); one written before they were
    JSON (``rng.pkl``) only with ``trust=true`` (:mod:`cnfctl.trust`), else refused in one line."""
    if (path / RNG).is_file() or not (path / RNG_PICKLE).is_file():
        return json.loads((path / RNG).read_text())
    if not trusted():
        raise refusal(path / RNG_PICKLE, "RNG states saved as a pickle")
    with (path / RNG_PICKLE).open("rb") as f:
        return pickle.load(f)  # noqa: S301 - trust=true


def check_zip(path: Path, members: Sequence[str] = ("data",)) -> None:
    """Refuse a damaged zip file (a truncated or corrupted ``model.zip``; an SB3 model holds
    ``data``): a one-line :class:`ConfigError` naming it."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            missing = [m for m in members if m not in z.namelist()]
    except Exception as exc:  # noqa: BLE001 - missing, truncated, not a zip at all
        raise ConfigError(f"{path} is damaged ({type(exc).__name__}: {first_line(exc)})") from None
    if bad is not None:
        raise ConfigError(f"{path} is damaged ({bad} fails its CRC check)")
    if missing:  # a truncated file can end in the central directory of a zip stored inside it
        raise ConfigError(f"{path} is damaged (no {missing[0]!r} in it: truncated?)")


def git_commit(root: Path | None = None) -> str:
    """``<sha>`` of the source tree at ``root`` (default: this checkout; ``<sha>-dirty`` with
    uncommitted changes outside ``results/``, the committed outputs a running study rewrites),
    or ``unknown``."""
    root = root or Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            [
                *("git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"),
                *("--", ".", ":(exclude)results"),
            ],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{sha}-dirty" if dirty else sha


def versions(packages: Iterable[str] = VERSIONED) -> str:
    """``"torch=2.13.0 stable-baselines3=2.9.2 ..."`` for the installed packages."""
    out = []
    for name in packages:
        try:
            out.append(f"{name}={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            out.append(f"{name}=missing")
    return " ".join(out)


def shown_path(path: Path) -> str:
    """``path`` relative to the working directory if it is inside it, a file of the package's
    ``conf/`` as ``conf/…``, else as it is (what outputs meant to be committed write, instead of
    a machine's absolute folders).

    >>> from cnfctl.config import CONF_DIR
    >>> shown_path(CONF_DIR / "tune" / "nn.yaml")  # from any working folder
    'conf/tune/nn.yaml'
    """
    from cnfctl.config import CONF_DIR

    resolved = Path(path).resolve()
    for base, prefix in ((Path.cwd().resolve(), ""), (CONF_DIR.resolve(), "conf/")):
        if resolved.is_relative_to(base):
            return prefix + str(resolved.relative_to(base))
    return str(path)


def command_line(command: str | None = None) -> str:
    """The command to record with a run: ``command``, or this process's ``cnfctl …`` argv."""
    return command or shlex.join(["cnfctl", *sys.argv[1:]])

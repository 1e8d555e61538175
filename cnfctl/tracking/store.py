"""The tracking store and its runs (MLflow): the store's URI, experiments, creating, writing,
ending and reading runs, and which process holds a run.

Everything a command records goes through the functions here: the store's URI
(:func:`configure`), experiments, run creation (:func:`create_run`: tags, params in batches,
the run folder's ``config.yaml`` and ``command.txt``, the status), tags, params, metrics,
artifacts, and how runs end (:func:`terminate`, :func:`end_run`, :func:`mark_not_started`, a
parent's status from its children's, :func:`rolled_up`). Every write retries on a locked store
(:func:`retry`).

The default store is SQLite under ``runs/`` (``conf/tracking/default.yaml``);
``MLFLOW_TRACKING_URI`` or ``tracking.uri=...`` point elsewhere (a file store, or an MLflow server
for many parallel writers).

>>> rolled_up(["FINISHED", "KILLED"]), rolled_up(["FINISHED", "FAILED", "KILLED"])
('KILLED', 'FAILED')
"""

from __future__ import annotations

import contextlib
import getpass
import logging
import math
import os
import socket
import time
import urllib.request
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from cnfctl import runs
from cnfctl.errors import ConfigError, first_line, require
from cnfctl.outputs import check_writable
from cnfctl.tracking.server_wait import bound_wait

T = TypeVar("T")

#: MLflow's longest param value [characters]: longer values are cut to it.
PARAM_LIMIT = 6000
#: The longest tag value we write [characters] (error messages, lists of run ids).
TAG_LIMIT = 4000
#: Statuses of a run that has ended.
TERMINAL = ("FINISHED", "FAILED", "KILLED")

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
#: cnfctl prints its own links; MLflow would print two "View run" lines per ended run over http.
os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")


def _quiet() -> None:
    """MLflow's SQLite store and alembic are chatty at INFO; users want our output, not theirs.
    The store's own log of a database error (a traceback at ERROR) is left out: the exception
    itself reaches us, and becomes one line (:class:`TrackingError`) or a FAILED run."""
    for name in ("alembic", "mlflow", "urllib3"):
        logging.getLogger(name).setLevel(logging.WARNING)
    logging.getLogger("mlflow.store.db.utils").setLevel(logging.CRITICAL)


class TrackingError(ConfigError):
    """The tracking store cannot be used (one-line message naming the URI and what to do)."""


#: How long a process waits for another one that is creating a new SQLite store's tables [s].
LOCK_TIMEOUT = 300.0

#: The SQLite store in use: its path and the (device, inode) of its file, to notice a store that
#: is deleted (or replaced) while a command runs.
_STORE: dict[str, Any] = {}


def sqlite_path(uri: str) -> Path | None:
    """The file of a ``sqlite:///`` URI (None for other stores).

    >>> str(sqlite_path("sqlite:////data/m.db")), sqlite_path("http://host:5000")
    ('/data/m.db', None)
    """
    return Path(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None


def is_server(uri: str) -> bool:
    """Is ``uri`` a tracking server (``http://``, ``https://``), not a local store?

    >>> is_server("http://host:5000"), is_server("sqlite:///runs/mlflow.db"), is_server("file:x")
    (True, False, False)
    """
    return uri.startswith(("http://", "https://"))


def store_exists(uri: str) -> bool:
    """Does the store ``uri`` exist (a SQLite file, a file store's folder; servers: True)?
    Commands that only read or continue runs check this, so as not to create an empty store."""
    path = sqlite_path(uri)
    if path is not None:
        return path.is_file()
    if is_server(uri):
        return True
    return _file_store_folder(uri).is_dir()


def _file_store_folder(uri: str) -> Path:
    if uri.startswith("file:///"):
        return Path("/" + uri[len("file:///") :])
    return Path(uri[len("file:") :].lstrip("/") if uri.startswith("file:") else uri)


def _check_sqlite(uri: str, path: Path) -> None:
    """The folder of a SQLite store exists (created) and is writable, and so is the file."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TrackingError(
            f"tracking URI '{uri}' is not usable: cannot create {path.parent} ({exc.strerror})"
        ) from None
    if not os.access(path.parent, os.W_OK):
        raise TrackingError(f"tracking URI '{uri}' is not usable: {path.parent} is not writable")
    if path.exists() and not (path.is_file() and os.access(path, os.W_OK)):
        raise TrackingError(
            f"tracking store {path} is read-only (or not a file): make it writable "
            f"(chmod u+w {path}) or use another tracking.uri=sqlite:///FILE"
        )


def _check_uri(uri: str) -> None:
    """A store URI that can be used: a writable SQLite file, a file store, a live server."""
    path = sqlite_path(uri)
    if path is not None:
        _check_sqlite(uri, path)
    elif is_server(uri):
        try:
            urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=3)  # noqa: S310
        except Exception as exc:  # noqa: BLE001 - any failure means unreachable
            raise TrackingError(
                f"tracking URI '{uri}' is unreachable ({type(exc).__name__}); start the server "
                "or use the default tracking.uri=sqlite:///runs/mlflow.db"
            ) from None
    elif uri.startswith("file:") or "://" not in uri:
        try:
            _file_store_folder(uri).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TrackingError(f"tracking URI '{uri}' is not usable ({exc.strerror})") from None
    else:
        raise TrackingError(
            f"tracking URI '{uri}' has an unsupported scheme (use sqlite:///, file:, http:// or https://)"
        )


def settings(tracking: Mapping[str, Any]) -> tuple[str, str | None, float | None]:
    """``(uri, artifact_root, timeout)`` of a ``tracking`` config, what :func:`configure` takes
    (a run configured before a key existed has none of it)."""
    return str(tracking["uri"]), tracking.get("artifact_root"), tracking.get("timeout")


def configure(uri: str, artifact_root: str | None = None, timeout: float | None = None) -> str:
    """Point MLflow at ``uri`` after checking it can be used; return the URI actually used.

    A relative SQLite path (``sqlite:///runs/mlflow.db``) is relative to the working directory; its
    folder is created. A new SQLite store's tables are created here, under a file lock beside it
    (``<store>.lock``), so that processes started together on a new store wait for the first
    instead of migrating it at the same time. An ``http(s)`` URI must answer within a few
    seconds; each later request waits at most about ``timeout`` seconds (:func:`bound_wait`;
    None: MLflow's own retries). Artifacts of new experiments go to ``artifact_root`` (a folder
    that can be created or written; nothing is created here) or, without one, follow the store:
    beside a SQLite file (``<its folder>/mlartifacts``), inside a file store, where a server
    keeps them.
    """
    import mlflow

    _quiet()
    if timeout is not None and is_server(uri):
        bound_wait(float(timeout))
    _check_uri(uri)
    _STORE.clear()
    mlflow.set_tracking_uri(uri)
    path = sqlite_path(uri)
    if artifact_root is not None:
        check_writable(Path(artifact_root), "tracking.artifact_root")
    elif path is not None:  # artifacts follow the store
        artifact_root = str(path.parent / "mlartifacts")
    if artifact_root is not None:
        os.environ["CNFCTL_ARTIFACT_ROOT"] = str(Path(artifact_root).resolve())
    else:  # a file store or a server keeps them where it keeps them
        os.environ.pop("CNFCTL_ARTIFACT_ROOT", None)
    if path is not None:
        _open_sqlite(path)
    return uri


def _sqlite_store(store_uri: str, artifact_uri: str | None = None) -> Any:
    """MLflow's SQLite tracking store whose default artifact root (the ``Default`` experiment's,
    created and kept by MLflow) is ``<the store's folder>/mlartifacts`` instead of ``./mlruns``
    in the working directory, which MLflow would create in every folder a command runs in."""
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    root = artifact_uri or str(sqlite_path(store_uri).resolve().parent / "mlartifacts")
    return SqlAlchemyStore(store_uri, root)


def _use_sqlite_store() -> None:
    """Build every ``sqlite:`` tracking store with :func:`_sqlite_store` (MLflow's store registry
    is how its plugins add schemes; the test of the ``./mlruns`` fault guards the hook)."""
    from mlflow.tracking._tracking_service import utils

    utils._tracking_store_registry.register("sqlite", _sqlite_store)


def _open_sqlite(path: Path) -> None:
    """Open the SQLite store (creating or migrating its tables) holding ``<store>.lock``; a
    lock file this call made is removed again when the store cannot be opened."""
    from filelock import FileLock, Timeout

    _use_sqlite_store()
    lock = Path(f"{path}.lock")
    made = not lock.exists()
    try:
        with FileLock(lock, timeout=LOCK_TIMEOUT):
            retry(lambda: mlflow_client().search_experiments(max_results=1))
    except Timeout:
        raise TrackingError(
            f"tracking store {path}: another process has held {lock} for over "
            f"{LOCK_TIMEOUT:.0f} s (creating the store's tables?); try again"
        ) from None
    except Exception as exc:  # noqa: BLE001 - a broken store: one line, not alembic's traceback
        if made:
            lock.unlink(missing_ok=True)
        if isinstance(exc, TrackingError):
            raise
        raise TrackingError(f"tracking store {path} cannot be opened: {first_line(exc)}") from None
    st = path.stat()
    _STORE.update(path=path, id=(st.st_dev, st.st_ino))


def check_store() -> None:
    """Raise :class:`TrackingError` if the SQLite store opened by :func:`configure` was deleted
    or replaced since (a new empty file in its place has none of our runs)."""
    path = _STORE.get("path")
    if path is None:
        return
    try:
        st = path.stat()
        same = (st.st_dev, st.st_ino) == _STORE["id"]
    except OSError:
        same = False
    if not same:  # and every later call says the same, without reaching the store again
        raise TrackingError(
            f"the tracking store {path} was deleted (or replaced) while cnfctl was using it; "
            "run folders and checkpoints are kept: restore the store and --resume"
        )


#: The experiment tag by which MLflow 3's UI picks the page an experiment opens on: runs
#: (``custom_model_development``), not GenAI traces.
KIND_TAG = "mlflow.experimentKind"
KIND = "custom_model_development"


def experiment_id(name: str) -> str:
    """The id of experiment ``name``, created (with artifacts under ``artifact_root``) if needed;
    it is marked as a model-training experiment (:data:`KIND_TAG`), so the UI opens on its runs."""
    import mlflow

    require(bool(str(name).strip()), f"experiment={name!r} must be a name (an MLflow experiment)")

    def get_or_create() -> str:
        exp = mlflow.get_experiment_by_name(name)
        if exp is not None:
            if exp.tags.get(KIND_TAG) != KIND:
                mlflow_client().set_experiment_tag(exp.experiment_id, KIND_TAG, KIND)
            return exp.experiment_id
        root = os.environ.get("CNFCTL_ARTIFACT_ROOT")
        location = Path(root, name).as_uri() if root else None
        return mlflow.create_experiment(name, artifact_location=location, tags={KIND_TAG: KIND})

    return retry(get_or_create)


def retry(fn: Callable[[], T], attempts: int = 8, first_wait: float = 0.2) -> T:
    """Call ``fn``, retrying with exponential back-off on transient store errors.

    SQLite allows one writer at a time; parallel runs that log to the same file occasionally see
    ``database is locked`` (or a race creating the same experiment). Retrying is enough.
    """
    wait = first_wait
    for i in range(attempts):
        check_store()
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001
            check_store()  # a store deleted under us: say so, not SQLite's "no such table"
            text = str(exc).lower()
            transient = "locked" in text or "unique constraint" in text or "already exists" in text
            if not transient or i == attempts - 1:
                raise
            time.sleep(wait)
            wait *= 2
    raise AssertionError("unreachable")  # pragma: no cover


def mlflow_client() -> Any:
    from mlflow.tracking import MlflowClient

    _quiet()  # mlflow resets its own loggers to INFO on import ("Creating initial … tables")
    return MlflowClient()


# ----------------------------------------------------------------------------- creating runs


def provenance_tags(command: str, source: str = "cnfctl train") -> dict[str, str]:
    """Tags that make a run self-describing: command, cwd, versions, git commit, user."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no passwd entry (some containers)
        user = "unknown"
    commit = runs.git_commit()
    return {
        "cnfctl.command": command,
        "cnfctl.cwd": os.getcwd(),
        "cnfctl.versions": runs.versions(),
        "cnfctl.git_commit": commit,
        "mlflow.source.git.commit": commit.removesuffix("-dirty"),
        "mlflow.source.name": source,
        "mlflow.source.type": "LOCAL",
        "mlflow.user": user,
    }


def create_run(
    experiment: str,
    name: str | None,
    tags: Mapping[str, Any],
    params: Mapping[str, Any] | None = None,
    *,
    config: dict[str, Any] | None = None,
    command: str | None = None,
    status: str | None = None,
) -> str:
    """Create a run of ``experiment`` (by name, created if needed) and return its id.

    ``tags`` are set at creation; ``params`` (default: the flattened ``config``) are logged as
    strings cut to :data:`PARAM_LIMIT`, 100 per batch. With ``config`` (a resolved training
    config) the run folder ``<train.out>/<experiment>/<run_id>/`` is created with
    ``config.yaml`` and ``command.txt`` (``command``) and named by the tag ``cnfctl.run_dir``.
    ``status`` (e.g. ``SCHEDULED``) is set last; a new run is ``RUNNING``.
    """
    from cnfctl.config import to_flat_dict

    client = mlflow_client()
    exp = experiment_id(experiment)
    clean = {k: str(v)[:TAG_LIMIT] for k, v in tags.items()}
    run_id = retry(lambda: client.create_run(exp, run_name=name, tags=clean)).info.run_id
    try:
        log_params(run_id, to_flat_dict(config) if params is None and config else params or {})
        if config is not None:
            folder = write_run_folder(config, run_id, command or "")
            set_tags(run_id, {"cnfctl.run_dir": str(folder)})
        if status is not None:
            set_status(run_id, status)
    except BaseException:  # interrupted or failed half-way: the run must not stay RUNNING
        with contextlib.suppress(Exception):
            mark_not_started(run_id, "KILLED", "stopped while it was being created")
        raise
    return run_id


def write_run_folder(config: dict[str, Any], run_id: str, command: str) -> Path:
    """``<train.out>/<experiment>/<run_id>/`` with ``config.yaml`` and ``command.txt``."""
    folder = runs.RunFolder(runs.run_dir(config, run_id))
    folder.create(config, command)
    return folder.path


@contextlib.contextmanager
def started_run(
    experiment: str,
    name: str | None,
    tags: Mapping[str, Any],
    params: Mapping[str, Any] | None = None,
) -> Iterator[str]:
    """:func:`create_run` for the block; the run ends FINISHED, or FAILED on an exception."""
    run_id = create_run(experiment, name, tags, params)
    try:
        yield run_id
    except BaseException:
        with contextlib.suppress(Exception):
            terminate(run_id, "FAILED")
        raise
    terminate(run_id, "FINISHED")


# ----------------------------------------------------------------------------- writing


def set_tags(run_id: str, tags: Mapping[str, Any]) -> None:
    """Set several tags of a run in one batch (values cut to :data:`TAG_LIMIT`)."""
    from mlflow.entities import RunTag

    client = mlflow_client()
    batch = [RunTag(k, str(v)[:TAG_LIMIT]) for k, v in tags.items()]
    if batch:
        retry(lambda: client.log_batch(run_id, tags=batch))


def log_params(run_id: str, params: Mapping[str, Any]) -> None:
    """Log params (strings cut to :data:`PARAM_LIMIT`), 100 per batch."""
    from mlflow.entities import Param

    client = mlflow_client()
    items = [Param(k, str(v)[:PARAM_LIMIT]) for k, v in params.items()]
    for i in range(0, len(items), 100):
        retry(lambda b=items[i : i + 100]: client.log_batch(run_id, params=b))


def log_metrics(run_id: str, metrics: Mapping[str, Any], step: int = 0) -> None:
    """Log metrics at one ``step`` (None and NaN values are left out)."""
    log_rows(run_id, [{"step": step, **metrics}], step_key="step")


def log_rows(run_id: str, rows: Sequence[Mapping[str, Any]], step_key: str = "env_steps") -> None:
    """Log epoch rows as metrics, the step of each being its ``step_key`` (default env steps),
    900 per batch; None and NaN values are left out."""
    from mlflow.entities import Metric

    client = mlflow_client()
    now = int(time.time() * 1000)
    metrics = [
        Metric(key=k, value=float(v), timestamp=now, step=int(row[step_key]))
        for row in rows
        for k, v in row.items()
        if k != step_key and v is not None and not (isinstance(v, float) and math.isnan(v))
    ]
    for i in range(0, len(metrics), 900):
        retry(lambda b=metrics[i : i + 900]: client.log_batch(run_id, metrics=b))


def logged_steps(run_id: str) -> set[int]:
    """Env-step counts of the epochs already logged for ``run_id`` (metric ``epoch``)."""
    client = mlflow_client()
    return {int(m.step) for m in retry(lambda: client.get_metric_history(run_id, "epoch"))}


def log_artifact(run_id: str, path: Path, artifact_path: str | None = None) -> None:
    """Log a file or a folder's contents as artifacts (nothing if ``path`` does not exist)."""
    client = mlflow_client()
    if path.is_dir():
        retry(lambda: client.log_artifacts(run_id, str(path), artifact_path))
    elif path.exists():
        retry(lambda: client.log_artifact(run_id, str(path), artifact_path))


def log_text(run_id: str, text: str, name: str) -> None:
    """Log ``text`` as the artifact ``name``."""
    client = mlflow_client()
    retry(lambda: client.log_text(run_id, text, name))


# ----------------------------------------------------------------------------- status


def set_status(run_id: str, status: str) -> None:
    """Set the status of a run that has not ended (``SCHEDULED``, ``RUNNING``)."""
    client = mlflow_client()
    retry(lambda: client.update_run(run_id, status=status))


def terminate(run_id: str, status: str) -> None:
    """End a run with ``status`` (FINISHED, FAILED or KILLED)."""
    client = mlflow_client()
    retry(lambda: client.set_terminated(run_id, status=status))


def end_run(
    run_id: str, status: str, tags: Mapping[str, Any] | None = None, force: bool = False
) -> str:
    """Best effort: end the run with ``status`` (and set ``tags``) unless it has ended already
    (``force``: end it anyway); return its status afterwards (``status`` if it cannot be read)."""
    with contextlib.suppress(Exception):
        current = status_of(run_id)
        if force or current not in TERMINAL:
            set_tags(run_id, tags or {})
            terminate(run_id, status)
            return status
        return str(current)
    return status


def mark_not_started(
    run_id: str, status: str = "KILLED", message: str = "stopped before it started"
) -> None:
    """End a (SCHEDULED) run that never ran; used by the launchers when a sweep stops early."""
    set_tags(run_id, {"cnfctl.note": message})
    terminate(run_id, status)


def rolled_up(statuses: Iterable[str]) -> str:
    """A parent's status from its children's: FINISHED if every one is, else FAILED if one
    failed, else KILLED."""
    s = set(statuses)
    return "FINISHED" if s <= {"FINISHED"} else "FAILED" if "FAILED" in s else "KILLED"


# ----------------------------------------------------------------------------- reading


def get_run(run_id: str) -> Any | None:
    """The MLflow run ``run_id`` (``run.info``, ``run.data.tags``…), None if the store has none."""
    from mlflow.exceptions import MlflowException

    client = mlflow_client()
    try:
        return retry(lambda: client.get_run(run_id))
    except MlflowException:
        return None


def status_of(run_id: str) -> str | None:
    """The status of a run (None if the store has no such run)."""
    run = get_run(run_id)
    return None if run is None else str(run.info.status)


#: The role (tag ``cnfctl.role``) of a sweep's per-configuration aggregate runs
#: (:mod:`cnfctl.tracking.aggregates`): children of the sweep's parent that train nothing.
AGGREGATE_ROLE = "aggregate"


def child_runs(run: Any, aggregates: bool = False) -> list[Any]:
    """The runs whose parent is ``run`` (a sweep's or a study's children): the runs that train,
    or with ``aggregates`` only its per-configuration aggregate runs."""
    client = mlflow_client()
    query = f"tags.mlflow.parentRunId = '{run.info.run_id}'"
    found = retry(lambda: client.search_runs([run.info.experiment_id], query, max_results=10000))
    return [r for r in found if (r.data.tags.get("cnfctl.role") == AGGREGATE_ROLE) == aggregates]


def last_step(run_id: str, keys: Sequence[str]) -> int | None:
    """The step of the latest value of the first of ``keys`` that ``run_id`` has logged."""
    client = mlflow_client()
    for key in keys:
        history = retry(lambda k=key: client.get_metric_history(run_id, k))
        if history:
            return max(int(m.step) for m in history)
    return None


def search_runs(experiment: str, query: str, max_results: int = 50000) -> list[Any] | None:
    """The runs of experiment ``experiment`` (by name) matching ``query``; None if there is no
    such experiment."""
    client = mlflow_client()
    exp = retry(lambda: client.get_experiment_by_name(experiment))
    if exp is None:
        return None
    found = retry(lambda: client.search_runs([exp.experiment_id], query, max_results=max_results))
    return list(found)


def run_alive(run: Any) -> bool:
    """Is this RUNNING run's process still alive on this host (tags ``cnfctl.host``,
    ``cnfctl.pid``)? Then it must not be resumed a second time."""
    tags = run.data.tags
    if run.info.status != "RUNNING" or tags.get("cnfctl.host") != socket.gethostname():
        return False
    try:
        pid = int(tags.get("cnfctl.pid", "0"))
    except ValueError:
        return False
    if pid <= 0 or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a live pid may have been reused: believe it only if it still runs Python
    try:
        return "python" in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="ignore")
    except OSError:
        return True


def process_tags() -> dict[str, str]:
    """Tags ``cnfctl.host`` and ``cnfctl.pid`` naming this process (what :func:`run_alive`
    checks): set on a run by the process that trains it, and on a sweep's parent run by the
    process that launches it."""
    return {"cnfctl.host": socket.gethostname(), "cnfctl.pid": str(os.getpid())}


def claim_run(run_id: str, folder: Path) -> None:
    """Mark a run as running in this process: status RUNNING, tags ``cnfctl.host``,
    ``cnfctl.pid`` (:func:`process_tags`) and ``cnfctl.run_dir``."""
    set_status(run_id, "RUNNING")
    set_tags(run_id, {**process_tags(), "cnfctl.run_dir": str(folder.resolve())})

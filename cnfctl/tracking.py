"""MLflow at the edge: one place that knows the store's URI, experiments and artifacts.

The default store is SQLite under ``runs/`` (``conf/tracking/default.yaml``);
``MLFLOW_TRACKING_URI`` or ``tracking.uri=...`` point elsewhere (a file store, or an MLflow server
for many parallel writers).
"""

from __future__ import annotations

import logging
import os
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from cnfctl.config import ConfigError

T = TypeVar("T")

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")


def _quiet() -> None:
    """MLflow's SQLite store and alembic are chatty at INFO; users want our output, not theirs."""
    for name in ("alembic", "mlflow", "urllib3"):
        logging.getLogger(name).setLevel(logging.WARNING)


class TrackingError(ConfigError):
    """The tracking store cannot be used (one-line message naming the URI and what to do)."""


def configure(uri: str, artifact_root: str | None = None) -> str:
    """Point MLflow at ``uri`` after checking it can be reached; return the URI actually used.

    A relative SQLite path (``sqlite:///runs/mlflow.db``) is relative to the working directory; its
    folder is created. An ``http(s)`` URI must answer within a few seconds.
    """
    import mlflow

    _quiet()
    if uri.startswith("sqlite:///"):
        path = Path(uri[len("sqlite:///") :])
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TrackingError(
                f"tracking URI '{uri}' is not usable: cannot create {path.parent} ({exc.strerror})"
            ) from None
        if not os.access(path.parent, os.W_OK):
            raise TrackingError(
                f"tracking URI '{uri}' is not usable: {path.parent} is not writable"
            )
    elif uri.startswith(("http://", "https://")):
        try:
            urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=3)  # noqa: S310
        except Exception as exc:  # noqa: BLE001 - any failure means unreachable
            raise TrackingError(
                f"tracking URI '{uri}' is unreachable ({type(exc).__name__}); start the server "
                "or use the default tracking.uri=sqlite:///runs/mlflow.db"
            ) from None
    elif uri.startswith("file:") or "://" not in uri:
        folder = Path(uri[len("file:") :].lstrip("/") if uri.startswith("file:") else uri)
        if uri.startswith("file:///"):
            folder = Path("/" + uri[len("file:///") :])
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TrackingError(f"tracking URI '{uri}' is not usable ({exc.strerror})") from None
    else:
        raise TrackingError(
            f"tracking URI '{uri}' has an unsupported scheme (use sqlite:///, file:, http:// or https://)"
        )
    mlflow.set_tracking_uri(uri)
    if artifact_root is not None:
        os.environ["CNFCTL_ARTIFACT_ROOT"] = str(Path(artifact_root).resolve())
    return uri


def experiment_id(name: str) -> str:
    """The id of experiment ``name``, created (with artifacts under ``artifact_root``) if needed."""
    import mlflow

    def get_or_create() -> str:
        exp = mlflow.get_experiment_by_name(name)
        if exp is not None:
            return exp.experiment_id
        root = os.environ.get("CNFCTL_ARTIFACT_ROOT")
        location = Path(root, name).as_uri() if root else None
        return mlflow.create_experiment(name, artifact_location=location)

    return retry(get_or_create)


def retry(fn: Callable[[], T], attempts: int = 8, first_wait: float = 0.2) -> T:
    """Call ``fn``, retrying with exponential back-off on transient store errors.

    SQLite allows one writer at a time; parallel runs that log to the same file occasionally see
    ``database is locked`` (or a race creating the same experiment). Retrying is enough.
    """
    wait = first_wait
    for i in range(attempts):
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001
            text = str(exc).lower()
            transient = "locked" in text or "unique constraint" in text or "already exists" in text
            if not transient or i == attempts - 1:
                raise
            time.sleep(wait)
            wait *= 2
    raise AssertionError("unreachable")  # pragma: no cover


def log_params_flat(params: dict[str, Any]) -> None:
    """Log a flat dict as MLflow params (stringified; long values cut to MLflow's limit)."""
    import mlflow

    clean = {k: (str(v) if len(str(v)) <= 6000 else str(v)[:6000]) for k, v in params.items()}
    items = list(clean.items())
    for i in range(0, len(items), 100):
        batch = dict(items[i : i + 100])
        retry(lambda b=batch: mlflow.log_params(b))

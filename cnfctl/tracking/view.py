"""What the MLflow UI needs of the store (``cnfctl ui``, docs/experiments.md): every experiment
marked and tagged for its runs table (the view itself:
:mod:`cnfctl.experiments.inspection.ui`), and the command that serves the UI.

>>> ui_command("sqlite:///runs/mlflow.db", 5000)[2:4]
['mlflow', 'ui']
"""

from __future__ import annotations

from collections.abc import Mapping

from cnfctl.errors import is_int, require
from cnfctl.tracking.store import KIND, KIND_TAG, mlflow_client, retry


def prepare_ui(tags: Mapping[str, str]) -> dict[str, str]:
    """Ready the store of :func:`configure` for the MLflow UI: every experiment is marked as
    model training (:data:`KIND_TAG`: the UI opens on its runs table) and carries the experiment
    tags ``tags`` (e.g. a shared runs-table view). Returns ``{experiment name: id}`` (active
    ones)."""
    client = mlflow_client()
    found = {}
    for exp in retry(lambda: client.search_experiments()):
        found[exp.name] = exp.experiment_id
        for key, value in {KIND_TAG: KIND, **tags}.items():
            if exp.tags.get(key) != value:
                eid = exp.experiment_id
                retry(lambda e=eid, k=key, v=value: client.set_experiment_tag(e, k, v))
    return found


def ui_command(uri: str, port: int) -> list[str]:
    """The ``mlflow ui`` command line on the store ``uri``, bound to 127.0.0.1, one worker
    (one user)."""
    import sys

    require(is_int(port) and 0 < port < 65536, f"port={port} must be a port number in 1..65535")
    return [
        sys.executable,
        "-m",
        "mlflow",
        "ui",
        "--backend-store-uri",
        uri,
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
        "--uvicorn-opts",
        "--log-level warning",
    ]

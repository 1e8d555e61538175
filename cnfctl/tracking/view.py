"""What the MLflow UI shows (``cnfctl ui``, docs/experiments.md): the runs table's view stored on
every experiment, and the command that serves the UI.

>>> ui_command("sqlite:///runs/mlflow.db", 5000)[2:4]
['mlflow', 'ui']
"""

from __future__ import annotations

from collections.abc import Sequence

from cnfctl.errors import is_int, require
from cnfctl.tracking.store import KIND, KIND_TAG, mlflow_client, retry

#: The key of the runs-table view :func:`prepare_ui` stores on every experiment (MLflow's
#: shared view state: ``#/experiments/<id>?viewStateShareKey=<key>`` opens it).
VIEW_KEY = "cnfctl"
#: The columns of that view: what compares training runs and sweeps at a glance.
VIEW_COLUMNS = (
    "metrics.`eval_success_rate`",
    "metrics.`eval_success_mean`",
    "metrics.`eval_success_std`",
    "metrics.`seeds_done`",
    "metrics.`success_rate`",
    "metrics.`return_mean`",
    "params.`group.policy`",
    "params.`group.algo`",
    "params.`group.exploration`",
    "params.`seed`",
    "attributes.`Duration`",
)


def view_state(columns: Sequence[str] = VIEW_COLUMNS) -> str:
    """The JSON of a runs-table view (MLflow's shared view state): ``columns`` shown, newest
    runs first, every run visible in the charts."""
    import json

    return json.dumps(
        {
            "selectedColumns": list(columns),
            "orderByKey": "attributes.start_time",
            "orderByAsc": False,
            "runsHiddenMode": "SHOW_ALL",
        }
    )


def prepare_ui() -> dict[str, str]:
    """Ready the store of :func:`configure` for the MLflow UI: every experiment is marked as
    model training (:data:`KIND_TAG`: the UI opens on its runs table) and holds the view
    :data:`VIEW_KEY` (:func:`view_state`). Returns ``{experiment name: id}`` (active ones)."""
    client = mlflow_client()
    found = {}
    for exp in retry(lambda: client.search_experiments()):
        found[exp.name] = exp.experiment_id
        tags = {KIND_TAG: KIND, f"mlflow.sharedViewState.{VIEW_KEY}": view_state()}
        for key, value in tags.items():
            if exp.tags.get(key) != value:
                eid = exp.experiment_id
                retry(lambda e=eid, k=key, v=value: client.set_experiment_tag(e, k, v))
    return found


def ui_command(uri: str, port: int) -> list[str]:
    """The ``mlflow ui`` command line on the store ``uri``, bound to 127.0.0.1, one worker
    (one user)."""
    import sys

    require(is_int(port) and 0 < port < 65536, f"--port {port!r} must be in 1..65535")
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

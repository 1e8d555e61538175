"""How long cnfctl waits for an MLflow tracking server over http(s) (``tracking.timeout``,
conf/tracking/default.yaml; docs/experiments.md, "Training runs"): MLflow reads its retry
settings from the environment at each request, so setting them bounds every later request."""

from __future__ import annotations

import os


def bound_wait(seconds: float) -> None:
    """Bound one MLflow request to an http(s) server, retries included, to about ``seconds``
    (MLflow's defaults wait about 15 minutes for a dead server): half of it for the back-offs
    between retries (0, 2f, 4f, ... s, whole seconds f), half for the attempts' timeouts (at
    least 5 s each, so that a slow answer of a loaded server is not taken for a dead one).

    >>> bound_wait(60); [os.environ[f"MLFLOW_HTTP_REQUEST_{k}"] for k in ("MAX_RETRIES",
    ...     "BACKOFF_FACTOR", "TIMEOUT")]
    ['4', '2', '6']
    """
    factor = max(1, int(seconds // 28))
    retries = 0
    while retries < 4 and factor * (2 ** (retries + 1) - 2) <= seconds / 2:
        retries += 1
    os.environ["MLFLOW_HTTP_REQUEST_MAX_RETRIES"] = str(retries)
    os.environ["MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR"] = str(factor)
    os.environ["MLFLOW_HTTP_REQUEST_BACKOFF_JITTER"] = "0"
    os.environ["MLFLOW_HTTP_REQUEST_TIMEOUT"] = str(max(5, int(seconds / 2 / (retries + 1))))

# MLflow tracking. The environment variable MLFLOW_TRACKING_URI wins over the default below;
# an explicit override (tracking.uri=...) wins over both.
uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///runs/mlflow.db}
# Where artifacts of a new experiment go (a folder; relative paths are relative to the working dir).
# null: they follow the store: beside a SQLite file (<its folder>/mlartifacts, so runs/mlartifacts
# for the default store), inside a file store, where an MLflow server keeps them.
artifact_root: null
# Longest wait for an MLflow tracking server (http/https) [s], its retries included: a server that
# stops answering stops a training run at its next checkpoint, within about this long; the run
# folder keeps every epoch and `cnfctl train --resume RUN_ID` continues it (docs/tracking.md).
timeout: 60

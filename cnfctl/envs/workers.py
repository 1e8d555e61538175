"""Worker processes that step a run's environments (``train.workers``; docs/experiments.md).

A run with ``train.workers = W > 1`` holds its ``n`` environments in ``W`` processes: env ``i``
lives in process ``i mod W``, process 0 being the run's own. :func:`make_envs` builds them and
returns one list in which the envs of the other processes are :class:`RemoteEnv` stand-ins; the
learners step that list as they step a list of local envs. :func:`each` applies one call to many
envs at once: the calls of every worker's share go out in one message, the run's own share is
stepped meanwhile, then the answers come back in order. So one lockstep step of a batch (ARS's
candidates, PPO's vec env) costs one round trip per worker, and each env sees exactly the calls
it would see in one process: the same seeds, the same actions, in the same order, so the
episodes are bit for bit those of one process.

Workers ignore SIGINT, SIGTERM, SIGHUP, SIGUSR1 and SIGUSR2 (the run's own process decides how
a run stops: :mod:`cnfctl.learners.stop`), run torch (if anything imports it) on one thread, and
end when the run closes them (:func:`close`), or when their pipe breaks because the run's process
is gone: no orphans. An error in a worker is raised in the run's process.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym

from cnfctl.schema.train import LauncherSettings

__all__ = ["RemoteEnv", "close", "count", "each", "make_envs", "reset_from"]

#: Signals a worker ignores: the run's own process handles them (and then closes its workers).
IGNORED = ("SIGINT", "SIGTERM", "SIGHUP", "SIGUSR1", "SIGUSR2")
#: Seconds a worker gets to close its envs and exit before it is terminated.
JOIN_S = 5.0


def count(workers: Any, launcher: LauncherSettings | Mapping[str, Any], n_envs: int) -> int:
    """The processes a run of ``n_envs`` envs steps them in: ``train.workers``, or for ``auto``
    what this machine allows: its cores (this process's CPU affinity) shared by the launcher's
    ``jobs``; in a Slurm task (``launcher=slurm``, ``cluster=slurm``) the task's ``cpus``. Never
    more than the envs. ``launcher`` is read by key: a :class:`LauncherSettings` answers so, and
    so does the partial mapping of a config that has no launcher group (``{}``: one job here).

    >>> count(3, {"name": "serial", "jobs": 1}, 32), count(4, {}, 2)
    (3, 2)
    >>> count("auto", {"name": "slurm", "cluster": "slurm", "cpus": 2, "jobs": 16}, 32)
    2
    """
    if workers == "auto":
        if launcher.get("name") == "slurm" and launcher.get("cluster") == "slurm":
            workers = int(launcher.get("cpus", 1))
        else:
            jobs = max(1, int(launcher.get("jobs", 1)))
            workers = len(os.sched_getaffinity(0)) // jobs
    return max(1, min(int(workers), n_envs))


def reset_from(env: Any, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
    """``env.reset(seed=seed, options=options)`` (a call :func:`each` can send to a worker)."""
    return env.reset(seed=seed, options=options) if options else env.reset(seed=seed)


def _attribute(env: Any, name: str) -> Any:
    return env.get_wrapper_attr(name)


class _Worker:
    """The run's end of one worker process and its pipe."""

    def __init__(self, index: int, make: Callable[[], Any], n: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.index = index
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_serve, args=(child, make, n), name=f"cnfctl-env-worker-{index}", daemon=True
        )
        self.process.start()
        child.close()

    def send(self, calls: list[tuple[int, Any, tuple[Any, ...]]]) -> None:
        self.conn.send(calls)

    def receive(self) -> Any:
        try:
            status, value = self.conn.recv()
        except EOFError:
            raise RuntimeError(
                f"env worker {self.index} (pid {self.process.pid}) ended unexpectedly "
                f"(exit code {self.process.exitcode})"
            ) from None
        if status == "err":
            raise value
        return value

    def close(self) -> None:
        if self.process.is_alive():
            with contextlib.suppress(BrokenPipeError, OSError):
                self.conn.send(None)
            self.process.join(JOIN_S)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(JOIN_S)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


class RemoteEnv(gym.Env):
    """Env ``slot`` of a worker process, as the run's process sees it: its spaces, and every
    call forwarded (one round trip each; :func:`each` batches them)."""

    def __init__(self, worker: _Worker, slot: int, spec: dict[str, Any]) -> None:
        self.worker, self.slot = worker, slot
        self.observation_space = spec["observation_space"]
        self.action_space = spec["action_space"]
        self.metadata = spec["metadata"]
        self.render_mode = spec["render_mode"]
        self.spec = spec["spec"]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        return each([self], reset_from, [(seed, options)])[0]

    def step(self, action: Any) -> Any:
        return each([self], "step", [(action,)])[0]

    def render(self) -> Any:
        return each([self], "render", [()])[0]

    def get_wrapper_attr(self, name: str) -> Any:
        return each([self], _attribute, [(name,)])[0]

    def close(self) -> None:
        """Nothing here: the worker closes its envs when it is closed (:func:`close`)."""


def owners(n: int, workers: int) -> list[int]:
    """The process of each of ``n`` envs: env ``i`` in process ``i mod workers``.

    >>> owners(5, 2)
    [0, 1, 0, 1, 0]
    """
    return [i % workers for i in range(n)]


def make_envs(make: Callable[[], Any], n: int, workers: int) -> list[Any]:
    """``n`` envs built by ``make()`` (picklable: workers are spawned), env ``i`` in process
    ``owners(n, workers)[i]``: the run's own envs as they are, the others as :class:`RemoteEnv`."""
    owner = owners(n, workers)
    slots = [i // workers for i in range(n)]  # env i is its process's (i // workers)-th
    procs = [_Worker(k, make, owner.count(k)) for k in range(1, workers)]
    try:
        own = [make() for _ in range(owner.count(0))]
        specs = [w.receive() for w in procs]
    except BaseException:
        for w in procs:
            w.close()
        raise
    return [
        own[slot] if k == 0 else RemoteEnv(procs[k - 1], slot, specs[k - 1])
        for k, slot in zip(owner, slots, strict=True)
    ]


def each(
    envs: Sequence[Any], fn: str | Callable[..., Any], args: Sequence[tuple[Any, ...]]
) -> list[Any]:
    """``fn(envs[i], *args[i])`` for every i (``fn`` a method name or a picklable function),
    the workers' envs in their processes while the run's own are stepped here; the results in
    the order of ``envs``."""
    out: list[Any] = [None] * len(envs)
    batches: dict[_Worker, list[tuple[int, int]]] = {}
    own = []
    for i, env in enumerate(envs):
        if isinstance(env, RemoteEnv):
            batches.setdefault(env.worker, []).append((i, env.slot))
        else:
            own.append(i)
    for worker, batch in batches.items():
        worker.send([(slot, fn, tuple(args[i])) for i, slot in batch])
    failure: BaseException | None = None
    try:
        for i in own:
            out[i] = _apply(envs[i], fn, args[i])
    except BaseException as exc:  # noqa: BLE001 - raised below, once every worker answered
        failure = exc
    for worker, batch in batches.items():
        try:
            for (i, _), value in zip(batch, worker.receive(), strict=True):
                out[i] = value
        except Exception as exc:  # noqa: BLE001 - the first failure is raised
            failure = failure or exc
    if failure is not None:
        raise failure
    return out


def close(envs: Sequence[Any]) -> None:
    """End the worker processes of ``envs`` (their envs closed), each once."""
    for worker in {id(e.worker): e.worker for e in envs if isinstance(e, RemoteEnv)}.values():
        worker.close()


def _apply(env: Any, fn: str | Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return getattr(env, fn)(*args) if isinstance(fn, str) else fn(env, *args)


def _serve(conn: Any, make: Callable[[], Any], n: int) -> None:
    """A worker: build ``n`` envs, then answer lists of calls until told to stop (None) or the
    pipe breaks."""
    for name in IGNORED:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        envs = [make() for _ in range(n)]
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
        env = envs[0]
        spec = {k: getattr(env, k) for k in ("observation_space", "action_space", "metadata")}
        conn.send(("ok", {**spec, "render_mode": env.render_mode, "spec": env.spec}))
    except Exception as exc:  # noqa: BLE001 - told to the run's process
        conn.send(("err", _sendable(exc)))
        return
    try:
        while (calls := conn.recv()) is not None:
            try:
                conn.send(("ok", [_apply(envs[slot], fn, args) for slot, fn, args in calls]))
            except Exception as exc:  # noqa: BLE001 - told to the run's process
                conn.send(("err", _sendable(exc)))
    except (EOFError, BrokenPipeError, OSError):
        pass  # the run's process is gone
    finally:
        for env in envs:
            env.close()


def _sendable(exc: Exception) -> Exception:
    """``exc`` if it survives pickling, else a RuntimeError with its text."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(exc).__name__}: {exc}")
    return exc

"""Stop requests of a training run: SIGTERM or Ctrl-C in this process, or a launcher's event.

A stop never kills a run mid-update: the run in progress finishes its current update (or drops
the interrupted rollout), checkpoints and ends KILLED; a second Ctrl-C aborts at once. The
launchers' worker processes install the handlers for their whole life
(:func:`install_stop_handlers`, with the parent's ``multiprocessing.Event``); a run in the main
thread installs them for its duration (:func:`graceful_stop`). Everything polls :data:`STOP`.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["STOP", "Stop", "graceful_stop", "install_stop_handlers"]


class Stop:
    """A stop request: SIGTERM / SIGINT in this process, or the launcher's shared ``event``.

    ``requeue`` says why when the run is to be resumed by its requeued Slurm job rather than end
    KILLED ("time limit", "requeued by Slurm"; :mod:`cnfctl.experiments.launch.slurm` sets it).
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.sigints = 0
        self.installed = False
        self.event: Any = None  # a multiprocessing.Event set by a launcher's parent process
        self.requeue: str | None = None

    def reset(self) -> None:
        self.signum, self.sigints, self.requeue = None, 0, None

    def handler(self, signum: int, frame: Any) -> None:  # noqa: ARG002
        if signum == signal.SIGINT:
            self.sigints += 1
            if self.sigints >= 2:
                raise KeyboardInterrupt
        if self.signum is None:
            self.signum = signum
            then = (
                f"the job is requeued ({self.requeue}) and resumes the run"
                if self.requeue
                else "run KILLED"
            )
            print(
                f"\n{signal.Signals(signum).name}: stopping after the current update "
                f"(checkpoint, {then}); Ctrl-C again aborts",
                file=sys.stderr,
                flush=True,
            )

    def request(self, signum: int = signal.SIGTERM) -> None:
        """Request a stop from code, as if ``signum`` had arrived (e.g. a worker whose launcher
        process died); no message is printed (stderr may be gone with the launcher)."""
        if self.signum is None:
            self.signum = signum

    def requested(self) -> bool:
        """True once a stop was requested (by a signal, or by the launcher's event)."""
        if self.signum is None and self.event is not None and self.event.is_set():
            self.signum = signal.SIGTERM
        return self.signum is not None


#: The stop request of this process.
STOP = Stop()


def install_stop_handlers(event: Any = None) -> None:
    """Install the stop handlers for the life of this process (the launchers' worker processes);
    ``event`` (a ``multiprocessing.Event``) lets the parent request a stop without a signal."""
    STOP.reset()
    STOP.event = event
    signal.signal(signal.SIGINT, STOP.handler)
    signal.signal(signal.SIGTERM, STOP.handler)
    STOP.installed = True


@contextlib.contextmanager
def graceful_stop() -> Iterator[Stop]:
    """Within the block, SIGTERM and the first Ctrl-C set :data:`STOP` instead of killing us.

    Nested use is a no-op; outside the main thread (where handlers cannot be set) it does nothing.
    """
    if STOP.installed or threading.current_thread() is not threading.main_thread():
        yield STOP
        return
    STOP.reset()
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, STOP.handler)
    STOP.installed = True
    try:
        yield STOP
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        STOP.installed = False

"""Stopping a training run cleanly on SIGTERM or SIGINT: finish the optimiser step, write last.pt, exit.

A machine that shuts down, a preempted cloud instance, `docker stop`, a scheduler's time limit and Ctrl-C all
send one of these signals. Without a handler the run dies mid-step and loses everything since its last
periodic checkpoint; with it, the trainer sees the request at the next step boundary and stops the way
`time_limit_s` does, so `--resume` continues from the step the signal arrived in. A second signal while the
first is pending falls back to the default action (Ctrl-C twice still stops at once).

DataLoader workers ignore both signals: a terminal's Ctrl-C or `kill -- -PGID` reaches the whole process
group, and a worker killed mid-batch would turn a clean stop into a crash. The workers still end with the
main process (the DataLoader shuts them down, and each one watches its parent).
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType
from typing import Any

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopRequests:
    """While active, SIGTERM and SIGINT set `received` instead of ending the process (main thread only)."""

    def __init__(self) -> None:
        self.received: signal.Signals | None = None
        self._previous: dict[signal.Signals, Any] = {}

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for number in STOP_SIGNALS:
                self._previous[number] = signal.signal(number, self._handle)
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()

    def _handle(self, number: int, frame: FrameType | None) -> None:
        if self.received is not None:  # asked twice: stop now, the usual way
            self.__exit__(None, None, None)
            signal.raise_signal(number)
            return
        self.received = signal.Signals(number)


def ignore_stop_signals_in_worker(worker_id: int) -> None:
    """DataLoader `worker_init_fn`: leave SIGTERM and SIGINT to the main process (see the module's doc)."""
    for number in STOP_SIGNALS:
        signal.signal(number, signal.SIG_IGN)

"""Stopping a run between two steps, for every trainer: SIGTERM, SIGUSR2 and a first Ctrl-C checkpoint and stop it."""

from __future__ import annotations

import contextlib
import logging
import signal
from collections.abc import Iterator
from typing import Any, Protocol

log = logging.getLogger("dpsac")

# SIGTERM: a pre-empted node; SIGUSR2: what a Slurm job is sent before its time limit or pre-emption (--signal)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, *([signal.SIGUSR2] if hasattr(signal, "SIGUSR2") else []))


class Interrupted(RuntimeError):
    """SIGTERM or SIGINT arrived: the run checkpointed at the end of its current step and stopped."""

    def __init__(self, signum: int, step: int) -> None:
        self.signum = signum
        super().__init__(
            f"{signal.Signals(signum).name} at step {step}: checkpointed; continue with the same command and --resume"
        )


class Stoppable(Protocol):
    signal: int | None  # the signal that asked the run to stop after its current step


@contextlib.contextmanager
def deferred_signals(trainer: Stoppable) -> Iterator[None]:
    """The stop signals ask the run to checkpoint and stop after its current step; a second Ctrl-C interrupts at
    once. Outside the main thread signals cannot be caught; nothing is changed."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if trainer.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        trainer.signal = signum
        log.warning("%s received: stopping after the current step", signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def ignore_stop_signals() -> None:
    """For a helper process of a run: the run alone answers the stop signals its process group receives."""
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)

"""How a run is ended from outside: SIGINT, SIGTERM and SIGHUP all become one StopSignal in the main thread,
which the pipeline turns into its safe stop (zero velocity, then hold), a finalised recording and the summary.

The first signal raises; one that arrives while the safe stop and the records are being written is logged and
deferred, so a supervisor that repeats SIGTERM cannot cut the safe stop short (SIGKILL still can: the log is
flushed per record and the video is fragmented, so both stay readable up to the last frame written).
"""
from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopSignal(BaseException):
    """A stop signal (BaseException like KeyboardInterrupt: `except Exception` does not swallow it)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        super().__init__(self.name)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _State:
    defer_depth = 0
    pending: int | None = None
    raised = False


_state = _State()


def _on_signal(signum: int, frame: object) -> None:
    name = signal.Signals(signum).name
    if _state.raised:
        log.warning("%s received while the safe stop runs; it goes on", name)
        return
    if _state.defer_depth > 0:
        log.warning("%s received while the run's safe stop / records are written; stopping right after", name)
        _state.pending = _state.pending or signum
        return
    _state.raised = True
    raise StopSignal(signum)


@contextlib.contextmanager
def signals_end_the_run() -> Iterator[None]:
    """Install the handlers (main thread only; elsewhere a no-op) and restore the previous ones on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in SIGNALS}
    _state.defer_depth, _state.pending, _state.raised = 0, None, False
    for sig in SIGNALS:
        signal.signal(sig, _on_signal)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def stop_under_way() -> None:
    """The run is ending for another reason (an exception): later signals are logged, not raised."""
    _state.raised = True


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Signals arriving inside this block are held until it ends (then raised, unless an exception is already
    on its way out, which carries the run's end)."""
    _state.defer_depth += 1
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        raise
    finally:
        _state.defer_depth -= 1
        if _state.defer_depth == 0 and _state.pending is not None and not failed and not _state.raised:
            signum, _state.pending = _state.pending, None
            _state.raised = True
            raise StopSignal(signum)


__all__ = ["SIGNALS", "StopSignal", "deferred_signals", "signals_end_the_run", "stop_under_way"]

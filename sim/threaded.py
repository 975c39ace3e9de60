"""One way to run a simulator loop in a thread and read its truth, shared by the PX4-protocol and
ArduPilot-JSON SITLs."""
from __future__ import annotations

import logging
import threading

from .plant import TruthLog, TruthState

log = logging.getLogger(__name__)


class ThreadedSim:
    """Subclasses define ``run(duration_s)`` (returning when ``self._stop`` is set), ``_close_io()``
    and set ``THREAD_NAME``; they call ``ThreadedSim.__init__`` before use and keep ``_truth`` (the
    latest TruthState), ``_log`` (a deque of TruthState) and ``_lock`` (guarding ``_log``)."""

    THREAD_NAME = "sim"

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None  # what stopped the thread, if anything

    @property
    def truth(self) -> TruthState:
        return self._truth

    def truth_log(self) -> TruthLog:
        """The kept truth history (any thread)."""
        with self._lock:
            return TruthLog.of(list(self._log))

    def start_thread(self, duration_s: float | None = None) -> threading.Thread:
        """run(duration_s) in a daemon thread; stop() ends it."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_logged, args=(duration_s,), name=self.THREAD_NAME,
                                        daemon=True)
        self._thread.start()
        return self._thread

    def _run_logged(self, duration_s: float | None) -> None:
        try:
            self.run(duration_s)
        except BaseException as e:  # keep the cause for the owner of the thread
            self.error = e
            log.exception("%s thread stopped", self.THREAD_NAME)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
            self._thread = None

    def close(self) -> None:
        self.stop()
        self._close_io()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""A child process's stderr, read in a thread: wait for a line, keep them all (the tests that
run ``gcs-swarm fly`` as a real subprocess and kill it)."""

from __future__ import annotations

import threading
import time


class Lines:
    """The child's stderr, read in a thread: wait for a line, keep them all."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._new:
                self.lines.append(line.rstrip())
                self._new.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        with self._new:
            while True:
                hit = next((ln for ln in self.lines if text in ln), None)
                if hit is not None:
                    return hit
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no {text!r} within {timeout_s:g} s: " + " | ".join(self.lines[-15:]))
                self._new.wait(left)

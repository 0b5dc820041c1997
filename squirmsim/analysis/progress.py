"""A one-line progress indicator on stderr, shown only when stderr is a terminal."""

from __future__ import annotations

import sys
import time


class Progress:
    """`with Progress("msd", total) as p: ... p.advance(n)`; silent unless stderr is a TTY."""

    def __init__(self, label: str, total: int, stream=None):
        self.label = label
        self.total = max(int(total), 1)
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = 0.0

    def advance(self, n: int = 1):
        self.done += n
        now = time.monotonic()
        # Redraw at most ~10 times a second: terminals are slow, loops are fast.
        if self.enabled and (now - self._last > 0.1 or self.done >= self.total):
            self._last = now
            pct = 100.0 * min(self.done, self.total) / self.total
            self.stream.write(f"\r{self.label}: {pct:5.1f}%")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

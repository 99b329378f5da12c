"""A terminal progress bar for long workflows (no dependency) (layer: IO)."""
import sys
import time


class ProgressBar:
    """A one-line progress bar on stderr (no dependency); ``enabled=False`` silences it.

    ``update(n, note)`` advances by ``n``; redraws at most ten times a second
    and always at the end.  ``close()`` ends the line.
    """

    def __init__(self, total, label="", enabled=True, stream=None, width=30):
        self.total = max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.done = 0
        self._start = time.monotonic()
        self._drawn = -1.0
        self._width_drawn = 0

    def update(self, n=1, note=""):
        self.done += n
        now = time.monotonic()
        if self.enabled and (now - self._drawn > 0.1 or self.done >= self.total):
            self._drawn = now
            filled = int(self.width * min(self.done / self.total, 1.0))
            bar = "#" * filled + "-" * (self.width - filled)
            line = (f"{self.label} [{bar}] {self.done}/{self.total} "
                    f"{now - self._start:6.1f}s {note}")
            self.stream.write("\r" + line.ljust(self._width_drawn))  # blank a longer old line
            self.stream.flush()
            self._width_drawn = len(line)

    def close(self):
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

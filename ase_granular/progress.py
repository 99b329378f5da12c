"""Progress of long workflows on stderr, in the form that suits where it goes (layer: IO).

- On a terminal: a live bar, tqdm's when tqdm is installed (the optional
  ``progress`` extra, ``pip install ase-granular[progress]``; the
  ``examples`` and ``test`` extras have it too).
- Elsewhere (a log file, a pipe, CI), and on a terminal without tqdm: plain
  lines, never a carriage return: one when the work starts, one at each
  tenth of it, one at least every ``interval`` seconds while nothing
  finishes, one at each change of phase (:meth:`ProgressBar.status`) and
  one at the end.

Either way the first line is written at once, before the first item ends.
"""
import sys
import threading
import time

PLAIN_INTERVAL = 60.0   # seconds between two plain lines while nothing finishes
LIVE_INTERVAL = 1.0     # seconds between two redraws of a live bar (its clock)


def _is_terminal(stream):
    try:
        return stream.isatty()
    except (AttributeError, ValueError):   # no isatty, or a closed stream
        return False


def _tqdm():
    """tqdm's bar class, or None when tqdm is not installed."""
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm


def _duration(seconds):
    if seconds < 100:
        return f"{seconds:.0f} s"
    if seconds < 6000:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class ProgressBar:
    """The progress of ``total`` items on ``stream`` (default stderr).

    Parameters
    ----------
    total : int
        Items in all, those already done included.
    label : str
        What is being done, at the start of each line ("sweep jam", "shear").
    enabled : bool
        False: write nothing.
    stream : file, optional
        Where to write (default ``sys.stderr``).  A live bar if it is a
        terminal and tqdm is installed, plain lines otherwise (see the module).
    initial : int
        Items already done before this run (a resumed sweep): shown as
        "k already recorded" and not counted in the rate.
    unit : str
        The name of an item ("tasks", "steps").
    interval : float
        Seconds between two plain lines while no item finishes.
    live : bool, optional
        Force the live bar (True; needs tqdm) or plain lines (False); default:
        by the stream and tqdm, as above.

    Notes
    -----
    ``update(n, note)`` advances by ``n`` items (``note``: the latest item's
    state, shown on the live bar and in the next plain line), ``status(note)``
    announces a change of phase ("starting 2 Dask workers"; the time left in
    the plain lines is estimated from the items done since the last phase
    announced before the first item ended), ``close()`` ends the output; also
    a context manager.  A daemon thread keeps the live bar's clock going, and
    writes the plain lines due while no item finishes.
    """

    def __init__(self, total, label="", enabled=True, stream=None, *, initial=0, unit="",
                 interval=PLAIN_INTERVAL, live=None):
        self.total = max(int(total), 0)
        self.done = min(max(int(initial), 0), self.total)
        self.initial = self.done
        self.label = label
        self.unit = unit
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.interval = float(interval)
        self.note = ""
        self._start = self._clock = time.monotonic()   # _clock: when the items began
        self._lock = threading.Lock()
        self._closed = False
        self._bar = None
        self._ticker = None
        self._stop = threading.Event()
        if not enabled:
            return
        tqdm = _tqdm() if live is not False and (live or _is_terminal(self.stream)) else None
        if live and tqdm is None:
            raise ImportError("a live progress bar needs tqdm: pip install tqdm")
        if tqdm is not None:
            self._bar = tqdm(total=self.total, initial=self.done, desc=self._description(),
                             unit=unit or "it", file=self.stream,
                             dynamic_ncols=True, leave=True, mininterval=0.1, smoothing=0.1)
            period = LIVE_INTERVAL
        else:
            self._next_tenth = self._tenth(self.done) + 1
            self._last_line = self._start
            self._line("started")
            period = min(self.interval, 1.0)
        self._ticker = threading.Thread(target=self._tick, args=(period,), daemon=True,
                                        name=f"ase-granular progress {label}")
        self._ticker.start()

    # ------------------------------------------------------------ what callers use
    def update(self, n=1, note=""):
        """Advance by ``n`` items; ``note``: the state of the latest one."""
        if not self.enabled or self._closed:
            return
        with self._lock:
            self.done = min(self.done + n, self.total)
            if note:
                self.note = note
            if self._bar is not None:
                if note:
                    self._bar.set_postfix_str(note, refresh=False)
                self._bar.update(n)
            elif self._tenth(self.done) >= self._next_tenth and self.done < self.total:
                self._next_tenth = self._tenth(self.done) + 1
                self._line()
        if self.done >= self.total:     # all done: the last line now, not at close()
            self.close()

    def status(self, note):
        """Announce a change of phase (a plain line at once; the live bar's note)."""
        if not self.enabled or self._closed:
            return
        with self._lock:
            self.note = note
            if self.done == self.initial:    # the phases before the first item are no rate
                self._clock = time.monotonic()
            if self._bar is not None:
                self._bar.set_postfix_str(note, refresh=True)
            else:
                self._line()

    def close(self):
        """End the output (the live bar's line stays); idempotent, and called by
        :meth:`update` once all items are done."""
        if not self.enabled or self._closed:
            return
        self._stop.set()
        if self._ticker is not None and self._ticker is not threading.current_thread():
            self._ticker.join()
        with self._lock:
            self._closed = True
            if self._bar is not None:
                self._bar.close()
            else:
                self._line("done" if self.done >= self.total else "stopped")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ plain lines
    def _description(self):
        already = f" ({self.initial} already recorded)" if self.initial else ""
        return f"{self.label}{already}"

    def _tenth(self, done):
        return 10 * done // self.total if self.total else 10

    def _line(self, event=""):
        """One plain line: counts, share, time, what is left, the note (under the lock)."""
        now = time.monotonic()
        self._last_line = now
        elapsed = now - self._start
        unit = f" {self.unit}" if self.unit else ""
        parts = [f"{self.done}/{self.total}{unit}"]
        if self.total:
            parts[0] += f" ({100 * self.done // self.total}%)"
        if event == "started":
            if self.initial:
                parts.append(f"{self.initial} already recorded")
        else:
            parts.append(_duration(elapsed))
            ran = self.done - self.initial
            if 0 < ran and self.done < self.total:
                rate = ran / max(now - self._clock, 1e-9)
                parts.append(f"about {_duration((self.total - self.done) / rate)} left")
        if event in ("stopped", "done"):
            parts.append(event)
        elif self.note:
            parts.append(self.note)
        label = f"{self.label}: " if self.label else ""
        self.stream.write(f"{label}{', '.join(parts)}\n")
        self.stream.flush()

    def _tick(self, period):
        while not self._stop.wait(period):
            with self._lock:
                if self._closed:
                    return
                if self._bar is not None:
                    self._bar.refresh()
                elif time.monotonic() - self._last_line >= self.interval:
                    self._line()

"""Interleaved timing: the things compared are timed in turn, round after round.

The machine is shared and noisy, so no case is timed in one long block: each
round runs every case for a short batch, in the same order, and the reported
figure is the median over all timed calls of a case (with the 10th and 90th
percentiles).  A case may have an untimed ``prepare`` step before each call
(e.g. a position change, so that ASE's result cache cannot answer).
"""
import time

import numpy as np


class Case:
    """One thing to time: ``run()`` is timed, ``prepare(i)`` (untimed) runs before call ``i``.

    ``i`` counts this case's own calls, so a ``prepare`` that alternates
    between states really alternates, whatever else is interleaved.
    """

    def __init__(self, key, run, prepare=None):
        self.key = key
        self.run = run
        self.prepare = prepare
        self.samples = []
        self.calls = 0

    def call(self):
        """One timed call (the prepare step is outside the clock); returns seconds."""
        if self.prepare is not None:
            self.prepare(self.calls)
        self.calls += 1
        t0 = time.perf_counter()
        self.run()
        return time.perf_counter() - t0


def summary(samples):
    """Median, min, p10, p90 (seconds) and count of a list of per-call times."""
    a = np.sort(np.asarray(samples, dtype=float))
    return {"median_s": float(np.median(a)), "min_s": float(a[0]),
            "p10_s": float(a[int(0.1 * (len(a) - 1))]),
            "p90_s": float(a[int(0.9 * (len(a) - 1))]), "calls": int(len(a))}


def interleaved(cases, rounds, batch_s, max_batch=2000, slow_s=1.0):
    """Time ``cases`` in ``rounds`` interleaved rounds; return ``{key: summary}``.

    Each case is first called twice untimed (warm-up: list builds, caches,
    anticipated properties; once if that first call took over ``slow_s``).
    Its batch size is then set from the last warm-up call so that a batch
    lasts about ``batch_s`` seconds (at least one call, at most ``max_batch``).
    """
    batches = {}
    for case in cases:
        case.samples = []
        last = case.call()
        if last < slow_s:
            last = case.call()
        batches[case.key] = int(min(max_batch, max(1, batch_s / max(last, 1e-7))))
    for _ in range(rounds):
        for case in cases:
            for _ in range(batches[case.key]):
                case.samples.append(case.call())
    return {case.key: summary(case.samples) for case in cases}


def interleaved_blocks(blocks, rounds):
    """Time whole blocks (each a callable returning ``(seconds, units)``), interleaved.

    For work that cannot be split into identical calls (an optimiser run of
    several steps, a loop of 1000 evaluations): every round runs each block
    once; the figure is the median over rounds of seconds per unit.
    Returns ``{key: summary}`` in seconds per unit.
    """
    per_unit = {key: [] for key in blocks}
    for _ in range(rounds):
        for key, block in blocks.items():
            seconds, units = block()
            per_unit[key].append(seconds / units)
    return {key: summary(v) for key, v in per_unit.items()}


def stopwatch(fn, *args, **kwargs):
    """``(seconds, result)`` of one call of ``fn``."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - t0, out


def interleaved_runs(optimisers, fmax, chunk, max_steps):
    """Run ASE-style optimisers to ``fmax``, ``chunk`` steps each in turn.

    ``optimisers`` maps keys to optimiser objects (``run(fmax, steps)``,
    ``nsteps``).  Rotating in chunks spreads machine noise evenly over them.
    Returns ``{key: {"seconds", "steps", "converged"}}``.
    """
    out = {key: {"seconds": 0.0, "steps": 0, "converged": False} for key in optimisers}
    pending = dict(optimisers)
    while pending:
        for key, opt in list(pending.items()):
            done = opt.nsteps
            t0 = time.perf_counter()
            converged = opt.run(fmax=fmax, steps=chunk)
            entry = out[key]
            entry["seconds"] += time.perf_counter() - t0
            entry["steps"] += opt.nsteps - done
            entry["converged"] = bool(converged)
            if converged or entry["steps"] >= max_steps:
                del pending[key]
    return out

"""How many threads one packing's kernels use, and how the list is split among them.

Layer: core settings, read by the kernels' Python entry points and the
compiled minimisers.  A threaded kernel splits the list's entries into
``chunks`` contiguous runs (one per thread), each owning a range of discs in
the list's spatial order (:func:`split_list`, a :class:`ChunkPlan`); nothing
races, and the result depends on the number of chunks only, never on the
scheduling: the same thread count gives the same bits.  Different thread
counts agree to round-off (the per-disc sums are associated differently);
one thread is the serial kernel itself.

``ASE_GRANULAR_THREADS`` in the environment, or :func:`set_threads` /
:func:`threads` at run time, chooses the count (default:
``NUMBA_NUM_THREADS``, numba's own, every core unless set).  It is the number
of chunks; they run on at most ``NUMBA_NUM_THREADS`` threads, so a count
above the cores gives the bits that many cores would, only slower.  Systems
below :data:`MIN_DISCS` discs (``ASE_GRANULAR_MIN_DISCS`` in the
environment, or ``min_discs=``) run serially whatever the setting: there a
parallel region's start costs more than it saves (measured in
``docs/performance.md``, "One packing on every core").

The threading layer is numba's choice (``NUMBA_THREADING_LAYER``: OpenMP
where it is installed, else numba's workqueue, which must not be entered
from two Python threads at once).  Ensembles spread over processes instead:
every task of :mod:`ase_granular.sweep` runs on one thread, whichever backend
runs it, so its records do not depend on the backend.

The setting is per process and read at each call; numba's own thread count
(``numba.set_num_threads``) is per thread and is set from it where a
threaded kernel starts.
"""
import contextlib
import os
from typing import NamedTuple

import numba
import numba.extending
import numpy as np

from .jit import inline, jit

#: systems with fewer discs run the serial kernels (measured crossover, see the module notes)
MIN_DISCS = 8192

_ENV = "ASE_GRANULAR_THREADS"
_ENV_MIN = "ASE_GRANULAR_MIN_DISCS"


#: the largest count accepted (a guard against a typo; chunks beyond the cores are allowed)
MAX_THREADS = 1024


def _checked(n, name):
    if isinstance(n, bool) or not isinstance(n, (int,)) and not hasattr(n, "__index__"):
        raise TypeError(f"{name} must be a whole number of threads, got {n!r}")
    n = int(n)
    if not 1 <= n <= MAX_THREADS:
        raise ValueError(f"{name} must be between 1 and {MAX_THREADS}, got {n}")
    return n


def _from_environment():
    text = os.environ.get(_ENV)
    if text is None or not text.strip():
        return numba.config.NUMBA_NUM_THREADS
    try:
        n = int(text)
    except ValueError:
        raise ValueError(f"{_ENV}={text!r} is not a whole number of threads") from None
    return _checked(n, _ENV)


def _min_discs_from_environment():
    text = os.environ.get(_ENV_MIN)
    if text is None or not text.strip():
        return MIN_DISCS
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise ValueError(f"{_ENV_MIN}={text!r} is not a whole number of discs >= 0")
    return n


_setting = {"threads": _from_environment(), "min_discs": _min_discs_from_environment()}


def get_threads():
    """The number of threads a large packing's kernels use."""
    return _setting["threads"]


def set_threads(n, min_discs=None):
    """Use ``n`` threads for one packing's kernels (1: serial); returns the previous count.

    ``min_discs`` (default :data:`MIN_DISCS`) is the size below which the
    kernels stay serial; 0 threads every call (for tests of the threaded
    path on small systems).
    """
    previous = _setting["threads"]
    _setting["threads"] = _checked(n, "threads")
    if min_discs is not None:
        if isinstance(min_discs, bool) or not isinstance(min_discs, int) or min_discs < 0:
            raise ValueError(f"min_discs must be a whole number >= 0, got {min_discs!r}")
        _setting["min_discs"] = min_discs
    return previous


@contextlib.contextmanager
def threads(n, min_discs=None):
    """Inside the block, use ``n`` threads (and ``min_discs``, as :func:`set_threads`)."""
    before = dict(_setting)
    set_threads(n, min_discs)
    try:
        yield
    finally:
        _setting.update(before)


def chunks_for(n_discs):
    """How many chunks a kernel on ``n_discs`` discs splits into now (1: the serial kernel).

    Sets numba's per-thread count to match (at most ``NUMBA_NUM_THREADS``)
    where it differs, so the chunks run on that many threads.
    """
    t = _setting["threads"]
    if t == 1 or n_discs < _setting["min_discs"]:
        return 1
    run_on = min(t, numba.config.NUMBA_NUM_THREADS)
    if numba.get_num_threads() != run_on:
        numba.set_num_threads(run_on)
    return t


class ChunkPlan(NamedTuple):
    """How the threaded kernels split a list (:func:`split_list`), each field ``chunks + 1``
    long: chunk ``t`` takes the zero-shift entries ``e_lo[t]..e_lo[t+1]``, owns discs
    ``d_lo[t]..d_lo[t+1]`` (internal order) and has spill rows ``s_off[t]..s_off[t+1]``."""

    e_lo: np.ndarray
    d_lo: np.ndarray
    s_off: np.ndarray


def _add_row(out, k, spill, r):
    """``out[k] += spill[r]``, element by element (compiled: :func:`_add_row_impl`)."""
    out[k] += spill[r]


@numba.extending.overload(_add_row, inline="always")
def _add_row_impl(out, k, spill, r):
    # scalar adds: a row's ``+=`` would be an array expression, which a parallel caller
    # turns into a parallel region of its own (and a temporary) for every row
    if out.ndim == 1:
        def add(out, k, spill, r):
            out[k] += spill[r]
    else:
        def add(out, k, spill, r):
            for c in range(out.shape[1]):
                out[k, c] += spill[r, c]
    return add


@inline
def add_spills(out, spill, d_lo, s_off):
    """Add each chunk's spill rows to ``out``, chunk after chunk: row ``r`` of chunk
    ``t``'s (``s_off[t] <= r < s_off[t+1]``) holds its entries' shares for disc
    ``d_lo[t+1] + r - s_off[t]``, past its own.  The one merge of the threaded kernels,
    the same bits for a given :class:`ChunkPlan`.  ``out`` has a row per disc, ``spill``
    ``s_off[-1]`` rows, both 1D or both 2D with the same columns."""
    for t in range(d_lo.shape[0] - 1):
        base = d_lo[t + 1] - s_off[t]
        for r in range(s_off[t], s_off[t + 1]):
            _add_row(out, base + r, spill, r)


@jit
def _split(i_p, j_p, inner, n, chunks):
    e_lo = np.empty(chunks + 1, np.int64)
    d_lo = np.empty(chunks + 1, np.int64)
    e_lo[0] = d_lo[0] = 0
    for t in range(1, chunks):
        p = max(t * inner // chunks, e_lo[t - 1])
        while 0 < p < inner and i_p[p] == i_p[p - 1]:
            p += 1
        e_lo[t] = p
        d_lo[t] = i_p[p] if p < inner else n
    e_lo[chunks] = inner
    d_lo[chunks] = n
    s_off = np.zeros(chunks + 1, np.int64)
    ordered = True
    for t in range(chunks):
        low = n
        i_top = j_top = 0
        for p in range(e_lo[t], e_lo[t + 1]):
            a = np.int64(i_p[p])
            b = np.int64(j_p[p])
            low = min(low, a, b)
            i_top = max(i_top, a)
            j_top = max(j_top, b)
        if e_lo[t] < e_lo[t + 1]:
            ordered &= (low >= d_lo[t]) & (i_top < d_lo[t + 1])
            s_off[t + 1] = max(j_top + 1 - d_lo[t + 1], 0)
    if not ordered:
        return np.array([0, inner], np.int64), np.array([0, n], np.int64), np.zeros(2, np.int64)
    for t in range(chunks):
        s_off[t + 1] += s_off[t]
    return e_lo, d_lo, s_off


def split_list(i_p, j_p, inner, n, chunks):
    """The :class:`ChunkPlan` of a half list for ``chunks`` threads.

    ``i_p, j_p`` the list's entries (internal order), the first ``inner`` of
    them of the zero shift, ``n`` discs.  The list keeps matscipy's order,
    ``i`` ascending and ``j > i`` in the zero shift, so a chunk that starts
    where ``i`` changes writes only to its own discs and to later ones; the
    later ones, ``j >= d_lo[t+1]``, go to its spill rows (the spatial order
    keeps them within about a row of bins: a thousand rows at N = 262144).
    The image entries (a boundary's worth) run serially after the chunks.  A
    list that broke that order (never seen) would get one chunk: the serial
    kernel.  Computed once per list build (:meth:`NeighbourList.chunk_plan
    <ase_granular.neighbours.NeighbourList.chunk_plan>`).
    """
    return ChunkPlan(*_split(i_p, j_p, int(inner), int(n), int(chunks)))

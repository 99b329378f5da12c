"""Exact sparse Hessian (dynamical matrix) of the disc energy.

Layer: analysis, on the calculator's pair view; the modes built on it are in
:mod:`ase_granular.modes`.  Each contact (``delta > 0``, the energy's test;
``D`` from disc i to the image of disc j, ``d = |D|``, ``n = D / d``) adds
the 2x2 block ``K = phi'' n n^T + (phi' / d)(I - n n^T)`` (the law of
:mod:`ase_granular.contact`) as ``+K`` on the diagonal blocks ``(i, i)``,
``(j, j)`` and ``-K`` on ``(i, j)``, ``(j, i)``.  Contacts with a disc's own
image and coincident discs add nothing.  The matrix is the exact Hessian at
the given configuration; for ``alpha < 2`` it diverges as a contact opens,
and for ``alpha <= 2`` a finite-difference check across a contact change
cannot agree with it.

Layout: a ``scipy.sparse`` CSR matrix in the user's disc order, rows
``x0, y0, x1, y1, ...`` (``ndim=2``) or with empty z rows and columns
(``ndim=3``, for ASE tools), sorted column indices, no duplicates (contacts of
one pair through several images summed), every disc's diagonal block present;
entries in energy / length**2.  One compiled kernel assembles it from the
cached list, reusing per-thread scratch arrays (``_workspace``), serially or
in the chunks of the list's plan (:mod:`ase_granular.threads`: the same
matrix, its diagonal blocks summed in another order).

Derivation: ``docs/theory.md``, section "The Hessian"; why the assembly is a
gather with a sorting network: ``docs/performance.md``, "Why the assembly
keeps its sorting network".
"""
import threading

import numpy as np
import scipy.sparse
from numba import prange

from .contact import derivatives, in_contact
from .jit import inline, jit, pjit
from .kernels import carries_overlaps, entry_geometry, entry_vector
from .threads import add_spills


_DIAGONAL = (1 << 32) - 1          # contact number of a diagonal block in a row key

_NETWORK = 8                       # keys sorted by the fixed network
_LAST = np.int64(0x7FFFFFFFFFFFFFFF)  # sorts after every key


@inline
def _cas(a, b):
    return min(a, b), max(a, b)


@inline
def _padded(keys, w, hi):
    """``keys[w]`` inside the row, the largest key past its end (a load, then a select)."""
    value = keys[min(w, hi - 1)]
    return value if w < hi else _LAST


@inline
def _sort_network(keys, lo, hi):
    """Sort ``keys[lo:hi]`` (at most 8) with the optimal 19-comparator network.

    Reads are clamped into the row and padded with the largest key; all 8
    slots from ``lo`` are written (the row owns them: see the row sizes).
    """
    a0 = keys[lo]
    a1 = _padded(keys, lo + 1, hi)
    a2 = _padded(keys, lo + 2, hi)
    a3 = _padded(keys, lo + 3, hi)
    a4 = _padded(keys, lo + 4, hi)
    a5 = _padded(keys, lo + 5, hi)
    a6 = _padded(keys, lo + 6, hi)
    a7 = _padded(keys, lo + 7, hi)
    a0, a2 = _cas(a0, a2)
    a1, a3 = _cas(a1, a3)
    a4, a6 = _cas(a4, a6)
    a5, a7 = _cas(a5, a7)
    a0, a4 = _cas(a0, a4)
    a1, a5 = _cas(a1, a5)
    a2, a6 = _cas(a2, a6)
    a3, a7 = _cas(a3, a7)
    a0, a1 = _cas(a0, a1)
    a2, a3 = _cas(a2, a3)
    a4, a5 = _cas(a4, a5)
    a6, a7 = _cas(a6, a7)
    a2, a4 = _cas(a2, a4)
    a3, a5 = _cas(a3, a5)
    a1, a4 = _cas(a1, a4)
    a3, a6 = _cas(a3, a6)
    a1, a2 = _cas(a1, a2)
    a3, a4 = _cas(a3, a4)
    a5, a6 = _cas(a5, a6)
    keys[lo] = a0
    keys[lo + 1] = a1
    keys[lo + 2] = a2
    keys[lo + 3] = a3
    keys[lo + 4] = a4
    keys[lo + 5] = a5
    keys[lo + 6] = a6
    keys[lo + 7] = a7


@inline
def contact_stiffness(overlap_p, given, p, dx, dy, sigma, k, alpha):
    """``(d, phi'(d), phi''(d))`` of one pair, or d = -1 when it does not contribute.

    A pair contributes when it is in contact by the energy's test
    (:func:`ase_granular.contact.in_contact`) at a non-zero distance; its
    overlap is :func:`ase_granular.kernels.entry_geometry`'s (``overlap_p`` the
    view's, read before the caller's loop).
    """
    d, delta = entry_geometry(overlap_p, given, p, dx, dy, sigma)
    if not (in_contact(delta) and d > 0.0):
        return -1.0, 0.0, 0.0
    phi1, phi2 = derivatives(delta, k, alpha)
    return d, phi1, phi2


@inline
def _block_of(phi1, phi2, d, dx, dy):
    """The 2x2 block ``K = phi'' n n^T + (phi' / d)(I - n n^T)`` of a contact at ``D = (dx, dy)``,
    ``d = |D|``: ``(kxx, kxy, kyy)``."""
    inv = 1.0 / d
    nx = dx * inv
    ny = dy * inv
    ct = phi1 * inv
    return phi2 * nx * nx + ct * ny * ny, (phi2 - ct) * nx * ny, phi2 * ny * ny + ct * nx * nx


@inline
def _add_end(diag, keys, fill, q, other_block, c, kxx, kxy, kyy):
    """One end ``q`` of contact ``c``: its block added to ``q``'s diagonal, and a key
    (``other_block`` as the column) in ``q``'s row."""
    diag[q, 0] += kxx
    diag[q, 1] += kxy
    diag[q, 2] += kyy
    keys[fill[q]] = (other_block << 32) | c
    fill[q] += 1


@inline
def _gather(pairs, block, kk, diag, keys, fill, given):
    """The contacts' blocks ``K`` (``kk``), their sums per disc (``diag``) and the row keys
    of :func:`hessian_csr` (``given`` a constant: the view's own overlaps); returns the
    contacts."""
    radii, k, alpha = pairs.radius_n, pairs.k, pairs.alpha
    overlap_p, vector_pc = pairs.overlap_p, pairs.vector_pc
    nc = 0
    for p in range(pairs.i_p.shape[0]):
        i, j, dx, dy = entry_vector(pairs, vector_pc, given, p)
        if i == j or block[i] < 0 or block[j] < 0:   # self-image: no dependence on x
            continue
        d, phi1, phi2 = contact_stiffness(overlap_p, given, p, dx, dy, radii[i] + radii[j], k,
                                          alpha)
        if d < 0.0:
            continue
        kxx, kxy, kyy = _block_of(phi1, phi2, d, dx, dy)
        kk[nc, 0] = kxx
        kk[nc, 1] = kxy
        kk[nc, 2] = kyy
        _add_end(diag, keys, fill, i, block[j], nc, kxx, kxy, kyy)
        _add_end(diag, keys, fill, j, block[i], nc, kxx, kxy, kyy)
        nc += 1
    return nc


@inline
def _hessian_csr(pairs, index, kept, ndim, work_i, work_f, plan, threaded):
    """The body of :func:`hessian_csr`, its disc and row loops in the chunks of ``plan`` (a
    :class:`~ase_granular.threads.ChunkPlan` of the list) and, if ``threaded`` (a
    constant), its counts and gather too: each chunk adds its contacts to its own discs'
    rows and leaves those of a later chunk's disc for a serial pass in chunk order, then
    the image entries (``docs/theory.md``, "Threads: the split of the list").  A contact
    is then numbered by its list entry, not by its rank among the contacts, which orders
    a row's repeated pairs alike: only the diagonal blocks' sums are associated
    differently.  One chunk and not ``threaded`` is the serial assembly."""
    order = pairs.order_n
    pi = pairs.i_p
    pj = pairs.j_p
    n = order.shape[0]
    n_kept = kept.shape[0]
    m = pi.shape[0]
    e_lo, d_lo, s_off = plan
    chunks = d_lo.shape[0] - 1
    block = work_i[0:n]                  # row block of each internal disc, or -1
    internal = work_i[n:2 * n]           # internal number of each user disc
    bptr = work_i[2 * n:3 * n + 1]       # first block of each internal row
    fill = work_i[3 * n + 1:4 * n + 1]   # next free block of each internal row
    unique = work_i[4 * n + 1:5 * n + 1]  # distinct columns of each internal row
    for t in prange(chunks):
        for q in range(d_lo[t], d_lo[t + 1]):
            block[q] = index[order[q]]
            internal[order[q]] = q
    # room for a block per listed pair in both rows (an upper bound), the diagonal first
    bptr[:] = 0
    first = 0
    if threaded:
        first = e_lo[chunks]
        spill = np.zeros(s_off[chunks], np.int64)
        for t in prange(chunks):   # zero shift: i < j, i a disc of the chunk's own
            own_hi = d_lo[t + 1]
            for p in range(e_lo[t], e_lo[t + 1]):
                bptr[pi[p] + 1] += 1
                j = np.int64(pj[p])
                if j < own_hi:
                    bptr[j + 1] += 1
                else:
                    spill[s_off[t] + j - own_hi] += 1
        add_spills(bptr[1:], spill, d_lo, s_off)
    for p in range(first, m):
        if pi[p] != pj[p]:
            bptr[pi[p] + 1] += 1
            bptr[pj[p] + 1] += 1
    for t in range(n):       # at least _NETWORK slots per row: the sort writes all of them
        bptr[t + 1] = bptr[t] + max(bptr[t + 1] + 1, _NETWORK)
        fill[t] = bptr[t] + 1
    # a row's blocks are keys (column << 32 | contact number), the diagonal
    # block has contact number DIAGONAL; K is kept once per contact
    keys = work_i[5 * n + 1:5 * n + 1 + bptr[n]]
    for t in prange(chunks):
        for q in range(d_lo[t], d_lo[t + 1]):
            keys[bptr[q]] = (block[q] << 32) | _DIAGONAL
    kk = work_f[:3 * m].reshape((m, 3))                  # K of each contact: xx, xy, yy
    diag = work_f[3 * m:3 * (m + n)].reshape((n, 3))    # sum of K of each disc
    diag[:] = 0.0
    given = carries_overlaps(pairs)
    if threaded:
        _gather_chunked(pairs, block, kk, diag, keys, fill, plan, given)
    elif given:      # one copy of the gather for each: see entry_geometry
        _gather(pairs, block, kk, diag, keys, fill, True)
    else:
        _gather(pairs, block, kk, diag, keys, fill, False)
    # each row sorted by column, its distinct columns counted; memory is read in
    # internal order throughout
    unique[:] = 0
    for t in prange(chunks):
        _sort_rows(keys, bptr, fill, block, unique, d_lo[t], d_lo[t + 1])
    # user rows ndim q + r, r = 0, 1 (r = 2 empty), two entries per block
    indptr = np.empty(ndim * n_kept + 1, np.int32)
    pos = 0
    for q in range(n_kept):
        span = 2 * unique[internal[kept[q]]]
        indptr[ndim * q] = pos
        indptr[ndim * q + 1] = pos + span
        if ndim == 3:
            indptr[ndim * q + 2] = pos + 2 * span
        pos += 2 * span
    indptr[ndim * n_kept] = pos
    data = np.empty(pos)
    indices = np.empty(pos, np.int32)
    for t in prange(chunks):
        _write_rows(keys, bptr, fill, block, diag, kk, indptr, ndim, data, indices, d_lo[t],
                    d_lo[t + 1])
    return data, indices, indptr


@inline
def _gather_chunked(pairs, block, kk, diag, keys, fill, plan, given):
    """:func:`_gather` in the chunks of ``plan``, each contact numbered by its entry (the
    caller's notes): a chunk's contacts on its own discs in parallel, those on a later
    chunk's disc after, in chunk order, then the image entries.

    Each entry's first steps are :func:`_gather`'s, written out again: an inline
    helper for them that returns early made the serial gather twice as slow
    (6.6 against 3.3 ms at N = 16384, measured), and the serial path keeps its speed.
    """
    e_lo, d_lo, _ = plan
    chunks = d_lo.shape[0] - 1
    radii, k, alpha = pairs.radius_n, pairs.k, pairs.alpha
    overlap_p, vector_pc = pairs.overlap_p, pairs.vector_pc
    later = np.empty(max(e_lo[chunks], 1), np.int64)   # entries left for the serial pass
    counts = np.zeros(chunks, np.int64)
    for t in prange(chunks):
        own_hi = d_lo[t + 1]
        left = e_lo[t]
        for p in range(e_lo[t], e_lo[t + 1]):
            i, j, dx, dy = entry_vector(pairs, vector_pc, given, p)
            if i == j or block[i] < 0 or block[j] < 0:
                continue
            d, phi1, phi2 = contact_stiffness(overlap_p, given, p, dx, dy, radii[i] + radii[j],
                                              k, alpha)
            if d < 0.0:
                continue
            kxx, kxy, kyy = _block_of(phi1, phi2, d, dx, dy)
            kk[p, 0] = kxx
            kk[p, 1] = kxy
            kk[p, 2] = kyy
            _add_end(diag, keys, fill, i, block[j], p, kxx, kxy, kyy)
            if j < own_hi:
                _add_end(diag, keys, fill, j, block[i], p, kxx, kxy, kyy)
            else:
                later[left] = p
                left += 1
        counts[t] = left - e_lo[t]
    for t in range(chunks):
        for r in range(e_lo[t], e_lo[t] + counts[t]):
            p = later[r]
            _add_end(diag, keys, fill, pairs.j_p[p], block[pairs.i_p[p]], p, kk[p, 0], kk[p, 1],
                     kk[p, 2])
    for p in range(e_lo[chunks], pairs.i_p.shape[0]):
        i, j, dx, dy = entry_vector(pairs, vector_pc, given, p)
        if i == j or block[i] < 0 or block[j] < 0:
            continue
        d, phi1, phi2 = contact_stiffness(overlap_p, given, p, dx, dy, radii[i] + radii[j], k,
                                          alpha)
        if d < 0.0:
            continue
        kxx, kxy, kyy = _block_of(phi1, phi2, d, dx, dy)
        kk[p, 0] = kxx
        kk[p, 1] = kxy
        kk[p, 2] = kyy
        _add_end(diag, keys, fill, i, block[j], p, kxx, kxy, kyy)
        _add_end(diag, keys, fill, j, block[i], p, kxx, kxy, kyy)


@jit
def hessian_csr(pairs, index, kept, ndim, work_i, work_f):
    """The Hessian of the pair energy in CSR form, ``(data, indices, indptr)``.

    ``index[u]`` is the row-block number of the user's disc ``u`` (``-1``:
    left out, together with all its contacts) and ``kept`` the user indices
    of the row blocks (``index[kept[q]] = q``); ``ndim`` 2 or 3 coordinates per
    disc (the third row and column of each disc empty).  The other arguments
    are those of the :class:`~ase_granular.neighbours.PairView`.  ``work_i``
    (int64, at least ``14 N + 1 + 2 M`` for ``M`` listed pairs) and ``work_f``
    (float, at least ``3 (N + M)``) are scratch space, overwritten.  Indices
    are int32 (the caller checks the size).

    The blocks are gathered by internal (spatially ordered) disc, where the
    list's pairs are local in memory, and written out by user row at the end,
    each row sorted by column with repeated pairs summed.  Only the three
    output arrays are allocated.
    """
    n = pairs.order_n.shape[0]
    one = (np.array([0, 0], np.int64), np.array([0, n], np.int64), np.zeros(2, np.int64))
    return _hessian_csr(pairs, index, kept, ndim, work_i, work_f, one, False)


@pjit
def hessian_csr_threaded(pairs, index, kept, ndim, work_i, work_f, e_lo, d_lo, s_off):
    """:func:`hessian_csr` in the chunks of a :class:`~ase_granular.threads.ChunkPlan` of the
    list, a thread each: the same matrix, its diagonal blocks to round-off."""
    return _hessian_csr(pairs, index, kept, ndim, work_i, work_f, (e_lo, d_lo, s_off), True)


@inline
def _sort_rows(keys, bptr, fill, block, unique, lo_row, hi_row):
    """Internal rows ``lo_row..hi_row``: sort each row's keys by column (a fixed sorting
    network for up to 8 keys, the diagonal and 7 contacts, branch-free: rows are short and
    their columns random, where a branching sort mispredicts; odd-even transposition for
    longer rows), then count its distinct columns (two contacts of one pair through
    different images share a block).  Rows of left-out discs are skipped."""
    for t in range(lo_row, hi_row):
        if block[t] < 0:
            continue
        lo = bptr[t]
        hi = fill[t]
        if hi - lo <= _NETWORK:
            _sort_network(keys, lo, hi)
        else:                                   # more than 7 contacts: rare
            for sweep in range(hi - lo):
                for w in range(lo + (sweep & 1), hi - 1, 2):
                    ka = keys[w]
                    kb = keys[w + 1]
                    keys[w] = min(ka, kb)
                    keys[w + 1] = max(ka, kb)
        distinct = 1
        for w in range(lo + 1, hi):
            distinct += (keys[w] >> 32) != (keys[w - 1] >> 32)
        unique[t] = distinct


@inline
def _write_rows(keys, bptr, fill, block, diag, kk, indptr, ndim, data, indices, lo_row,
                hi_row):
    """Internal rows ``lo_row..hi_row`` into the CSR arrays (each row in its own place:
    sequential reads), a repeated pair's blocks summed."""
    for t in range(lo_row, hi_row):
        q = block[t]
        if q < 0:
            continue
        row0 = indptr[ndim * q] - 2
        row1 = indptr[ndim * q + 1] - 2
        previous = -1
        for w in range(bptr[t], fill[t]):
            key = keys[w]
            col = key >> 32
            c = key & _DIAGONAL
            if c == _DIAGONAL:
                vxx, vxy, vyy = diag[t, 0], diag[t, 1], diag[t, 2]
            else:
                vxx, vxy, vyy = -kk[c, 0], -kk[c, 1], -kk[c, 2]
            if col == previous:          # a repeated pair: add to its block
                data[row0] += vxx
                data[row0 + 1] += vxy
                data[row1] += vxy
                data[row1 + 1] += vyy
                continue
            previous = col
            row0 += 2
            row1 += 2
            cc = ndim * col
            indices[row0] = cc
            indices[row0 + 1] = cc + 1
            indices[row1] = cc
            indices[row1 + 1] = cc + 1
            data[row0] = vxx
            data[row0 + 1] = vxy
            data[row1] = vxy
            data[row1 + 1] = vyy


def disc_index(n, discs=None):
    """``(index, kept)``: row-block number of each disc (-1 if left out) and the kept discs.

    ``discs`` is None (all), a boolean mask of length ``n`` (True = kept) or
    an array of disc indices; kept discs keep their relative order.
    """
    if discs is None:
        kept = np.arange(n)
    else:
        discs = np.asarray(discs)
        if discs.dtype == bool:
            if discs.shape != (n,):
                raise ValueError(f"the disc mask must have shape ({n},), got {discs.shape}")
            kept = np.flatnonzero(discs)
        else:
            if discs.ndim != 1 or not np.issubdtype(discs.dtype, np.integer):
                raise TypeError("discs must be a boolean mask or an array of disc indices")
            kept = np.unique(discs)
            if len(kept) and (kept[0] < 0 or kept[-1] >= n):
                raise IndexError(f"disc indices must be in [0, {n})")
    index = np.full(n, -1, dtype=np.int64)
    index[kept] = np.arange(len(kept))
    return index, kept


_scratch = threading.local()


def _workspace(n, m):
    """Scratch arrays of :func:`hessian_csr` for N discs and M listed pairs, reused.

    Kept per thread and grown to the largest system seen (about
    136 N + 40 M bytes).  Reusing them saves the page faults of fresh allocations, which
    cost as much as the assembly itself at large N.
    """
    need_i, need_f = 14 * n + 1 + 2 * m, 3 * (m + n)
    wi, wf = getattr(_scratch, "ints", None), getattr(_scratch, "floats", None)
    if wi is None or len(wi) < need_i:
        wi = _scratch.ints = np.empty(need_i, np.int64)
    if wf is None or len(wf) < need_f:
        wf = _scratch.floats = np.empty(need_f)
    return wi, wf


def hessian_matrix(calc, atoms, ndim=2, discs=None):
    """Exact Hessian of the energy of ``atoms`` under ``calc`` (a GranularCalculator).

    Returns a ``scipy.sparse.csr_matrix`` of shape ``(ndim N, ndim N)``, rows
    and columns ``x0, y0, x1, y1, ...`` in the user's disc order (``ndim=3``
    adds an empty z row and column per disc).  ``discs`` (mask or indices)
    restricts the matrix to a subsystem: the Hessian of the energy of the
    contacts *between kept discs*, rows of the kept discs only, in their order
    (e.g. the rigid backbone with rattlers removed).  See ``docs/theory.md``, "The Hessian",
    for the formula and the treatment of self-images and contact onset.
    """
    if ndim not in (2, 3):
        raise ValueError(f"ndim must be 2 or 3, got {ndim!r}")
    pairs = calc.pair_view(atoms)
    index, kept = disc_index(len(atoms), discs)
    # upper bound of the entries: 4 per diagonal block and 8 per listed pair
    if 4 * len(kept) + 8 * len(pairs.i_p) >= 2 ** 31 - 1:
        raise ValueError("the Hessian is too large for 32-bit sparse indices")
    work = _workspace(len(pairs.order_n), len(pairs.i_p))
    plan = calc.chunk_plan()
    if plan is None:
        data, indices, indptr = hessian_csr(pairs, index, kept, ndim, *work)
    else:
        data, indices, indptr = hessian_csr_threaded(pairs, index, kept, ndim, *work, *plan)
    size = ndim * len(kept)
    out = scipy.sparse.csr_matrix((data, indices, indptr), shape=(size, size), copy=False)
    out.has_sorted_indices = True
    out.has_canonical_format = True
    return out

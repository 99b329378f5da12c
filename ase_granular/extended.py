r"""Pair separations and overlaps in double-double: energy, forces and stress near jamming.

Layer: core, beside :mod:`~ase_granular.kernels` (the same pair view, the same
contact law).  A position is a double-double ``x = hi + lo`` (two doubles,
``|lo| <= ulp(hi) / 2``): ``hi`` is ``atoms.positions``, ``lo`` is
``atoms.arrays["positions_lo"]`` (N x 3, z ignored).  The in-plane cell may
carry low parts too, ``atoms.info["cell_lo"]`` (3 x 3, only its in-plane 2 x 2
block nonzero): a relaxation at fixed pressure moves the cell by strains far
below ``eps``.  Only the pair vector ``D`` and the overlap ``delta`` are
formed in double-double::

    D      = (x_j - x_i) + n (H + H_lo)       (n integer, H the user's in-plane cell)
    |D|^2  = Dx^2 + Dy^2                      (double-double)
    delta  = (sigma^2 - |D|^2) / (sigma + |D|),   sigma = r_i + r_j (exact, double-double)

which avoids the cancellation of ``sigma - |D|``: ``delta`` comes out to a few
ulps of itself plus a few ``u^2 L`` (``u = 2^-53``, ``L`` the largest
coordinate), where the plain kernels carry ``u L``.

The calculator computes these overlaps once per configuration when the Atoms
carry ``positions_lo`` (:func:`pair_overlaps`) and hands them to every kernel
in the pair view (:attr:`~ase_granular.neighbours.PairView.overlap_p`): the
energy, forces, stress, contacts, rattlers, Hessian and elastic terms then
use the same law (:mod:`ase_granular.contact`) on those overlaps, in double,
with the double pair vector for the directions.  Results are float64.
Without ``positions_lo`` nothing is computed here and the view carries no
overlaps.  :func:`add_displacement` and :func:`deform` move both parts
exactly (a Newton step; an affine strain of the discs and the cell).

The error-free transformations (:func:`two_sum`, :func:`fast_two_sum`,
:func:`two_prod`) and the double-word sums and products (:func:`dd_add`,
:func:`dd_sub`, :func:`dd_mul`) are compiled and inlined.  Python 3.11 has
no ``math.fma``, so :func:`two_prod` is the package's one error-free
product, :func:`ase_granular.cell._two_product`, on LLVM's fused
multiply-add (:func:`ase_granular.jit.fma`).  Derivations and error bounds: ``docs/theory.md``, section
"Positions in double-double".
"""
import math

import numpy as np

from .cell import _two_product, inverse_2x2
from .interrupts import sigint_deferred
from .jit import inline, jit
from .kernels import inner_count, pair_distance
from .neighbours import PairView

#: the unit roundoff of double precision, ``2**-53``
U = 2.0 ** -53


# ------------------------------------------------------------ error-free transformations
@inline
def two_sum(a, b):
    """``(s, e)``: ``s = fl(a + b)`` and ``s + e = a + b`` exactly (Knuth; any ``a``, ``b``)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


@inline
def fast_two_sum(a, b):
    """``(s, e)``: ``s = fl(a + b)``, ``s + e = a + b`` exactly, for ``|a| >= |b|`` (Dekker)."""
    s = a + b
    return s, b - (s - a)


#: ``(p, e)``: ``p = fl(a b)``, ``p + e = a b`` exactly (a fused multiply-add)
two_prod = _two_product


@inline
def two_square(a):
    """``(p, e)``: ``p = fl(a^2)``, ``p + e = a^2`` exactly (:func:`two_prod` of ``a``
    with itself)."""
    return _two_product(a, a)


# ------------------------------------------------------------ double-word arithmetic
@inline
def dd_add(ah, al, bh, bl):
    """``a + b`` of two double-words, relative error at most ``3 u^2``.

    Joldes, Muller and Popescu's AccurateDWPlusDW (ACM TOMS 44, 2017): the
    bound holds however much ``a`` and ``b`` cancel.
    """
    sh, sl = two_sum(ah, bh)
    th, tl = two_sum(al, bl)
    sh, sl = fast_two_sum(sh, sl + th)
    return fast_two_sum(sh, sl + tl)


@inline
def dd_sub(ah, al, bh, bl):
    """``a - b`` of two double-words (:func:`dd_add` of ``-b``)."""
    return dd_add(ah, al, -bh, -bl)


@inline
def sloppy_add(ah, al, bh, bl):
    """``a + b`` of two double-words within ``3 u^2 (|a| + |b|)`` (SloppyDWPlusDW).

    Cheaper than :func:`dd_add`, but its error is bounded by the operands, not
    the result: what the pair vectors need, whose inputs carry errors of that
    size already.
    """
    sh, sl = two_sum(ah, bh)
    return fast_two_sum(sh, sl + (al + bl))


@inline
def dd_square(ah, al):
    """``a^2`` of a double-word, within ``3 u^2 a^2`` (:func:`two_square` of the high
    part, ``2 ah al`` added; ``al^2``, below ``u^4 a^2``, dropped)."""
    ph, pl = two_square(ah)
    return fast_two_sum(ph, pl + 2.0 * ah * al)


@inline
def dd_mul(ah, al, bh, bl):
    """``a b`` of two double-words, relative error at most ``7 u^2``.

    DWTimesDW1 of Joldes, Muller and Popescu (2017), with :func:`two_prod`.
    """
    ch, cl1 = two_prod(ah, bh)
    cl2 = ah * bl + al * bh
    return fast_two_sum(ch, cl1 + cl2)


@inline
def lattice_vector(n0, n1, H, H_lo):
    """``n0 (H + H_lo)[0] + n1 (H + H_lo)[1]`` (integers ``n0``, ``n1``; ``H_lo`` the
    cell's low parts, ``|H_lo| <= ulp(H) / 2``) as two double-words ``(xh, xl, yh, yl)``.

    The products with ``H`` are exact (:func:`two_prod`), their sum within
    ``3 u^2``; those with ``H_lo`` (of the size of ``u |n H|``) carry ``u`` of
    themselves, another ``u^2 |n H|``.
    """
    ph, pl = two_prod(n0, H[0, 0])
    qh, ql = two_prod(n1, H[1, 0])
    xh, xl = dd_add(ph, pl, qh, ql)
    xh, xl = fast_two_sum(xh, xl + (n0 * H_lo[0, 0] + n1 * H_lo[1, 0]))
    ph, pl = two_prod(n0, H[0, 1])
    qh, ql = two_prod(n1, H[1, 1])
    yh, yl = dd_add(ph, pl, qh, ql)
    yh, yl = fast_two_sum(yh, yl + (n0 * H_lo[0, 1] + n1 * H_lo[1, 1]))
    return xh, xl, yh, yl


@inline
def overlap_dd(dxh, dxl, dyh, dyl, ri, rj):
    """``(d, delta)`` of the pair vector ``D = (dx, dy)`` (double-words) and radii ``ri``, ``rj``.

    ``delta = (sigma^2 - |D|^2) / (sigma + d)``: ``sigma = ri + rj`` exact
    (:func:`two_sum`), ``sigma^2`` and ``|D|^2`` in double-double
    (:func:`dd_square`; the sum of two squares has no cancellation, so
    :func:`sloppy_add`), and their difference, where all the cancellation is,
    from a :func:`two_sum` of the high parts (exact: they agree to a factor
    of two) and the low parts.  ``delta`` carries a few ulps of itself and a few
    ``u^2 sigma`` (``docs/theory.md``, "Positions in double-double") where
    ``sigma - d`` in double carries an ulp of ``sigma``.  ``d = |D|`` in
    double (:func:`ase_granular.kernels.pair_distance`).  The twin of
    :func:`ase_granular.kernels.pair_geometry`, in other arithmetic.
    """
    x2h, x2l = dd_square(dxh, dxl)
    y2h, y2l = dd_square(dyh, dyl)
    r2h, r2l = sloppy_add(x2h, x2l, y2h, y2l)
    sh, sl = two_sum(ri, rj)
    s2h, s2l = dd_square(sh, sl)
    nh, nl = two_sum(s2h, -r2h)
    d = pair_distance(dxh, dyh, r2h)
    return d, (nh + (nl + (s2l - r2l))) / (sh + d)


@inline
def pair_vector_dd(X, O, i, j, o, shifted):
    """``D = (X_j - X_i) + O_o`` (rows ``xh, xl, yh, yl``): the pair vector of an entry
    in double-double (``shifted=False``: the zero shift, no image vector)."""
    dxh, dxl = sloppy_add(X[j, 0], X[j, 1], -X[i, 0], -X[i, 1])
    dyh, dyl = sloppy_add(X[j, 2], X[j, 3], -X[i, 2], -X[i, 3])
    if shifted:
        dxh, dxl = sloppy_add(dxh, dxl, O[o, 0], O[o, 1])
        dyh, dyl = sloppy_add(dyh, dyl, O[o, 2], O[o, 3])
    return dxh, dxl, dyh, dyl


@jit
def overlap(xi, xi_lo, xj, xj_lo, n, H, ri, rj, H_lo):
    """The overlap of disc ``i`` and the image ``n`` (integers, list of two) of disc ``j``.

    ``xi``, ``xj`` the positions' high parts (x, y), ``xi_lo``, ``xj_lo``
    their low parts, ``H`` the 2x2 cell (rows) and ``H_lo`` its low parts:
    :func:`overlap_dd` of ``D = x_j - x_i + n (H + H_lo)``, formed as the
    kernel forms it.  Returns ``(d, delta)``.  For tests and checks.
    """
    X = np.array([[xi[0], xi_lo[0], xi[1], xi_lo[1]], [xj[0], xj_lo[0], xj[1], xj_lo[1]]])
    O = np.empty((1, 4))
    O[0, 0], O[0, 1], O[0, 2], O[0, 3] = lattice_vector(float(n[0]), float(n[1]), H, H_lo)
    dxh, dxl, dyh, dyl = pair_vector_dd(X, O, 0, 1, 0, True)
    return overlap_dd(dxh, dxl, dyh, dyl, ri, rj)


# ------------------------------------------------------------ the kernel
@jit
def _prepare(positions, lo, x_nc, order_n, offset_sc, H, H_lo):
    """The discs and the image vectors of the list in double-double, in the user's lattice.

    The list places disc ``n`` at ``x_nc[n] = p - w`` (``w`` a lattice vector
    rounded to doubles) and an image at ``offset_sc[s]`` (rounded too).  The
    integers behind them in the user's basis ``H`` are recovered,
    ``q = rint((p - x_nc) H^-1)`` and ``t = rint(offset H^-1)``, and the
    lattice vectors rebuilt from them in double-double
    (:func:`lattice_vector`, with the cell's low parts ``H_lo``): ``X_n = (p +
    lo) - q (H + H_lo)``, ``O_s = t (H + H_lo)``.  Returns ``(X (N x 4: xh, xl,
    yh, yl), O (K x 4), worst, turns)``, ``worst`` the largest distance of a
    recovered fraction from its integer (a few ulps of the lattice
    coordinates; far below 1/2), ``turns`` a bound on ``|n0| + |n1|`` of any
    entry's lattice vector ``t + q_i - q_j`` (``H_lo`` moves its pair vector
    by at most ``turns max |H_lo|`` in each coordinate).
    """
    H_inv = inverse_2x2(H)
    n = x_nc.shape[0]
    X = np.empty((n, 4))
    worst = 0.0
    q_most = 0.0
    for m in range(n):
        u = order_n[m]
        wx = positions[u, 0] - x_nc[m, 0]
        wy = positions[u, 1] - x_nc[m, 1]
        fx = wx * H_inv[0, 0] + wy * H_inv[1, 0]
        fy = wx * H_inv[0, 1] + wy * H_inv[1, 1]
        q0 = np.rint(fx)
        q1 = np.rint(fy)
        worst = max(worst, abs(fx - q0), abs(fy - q1))
        q_most = max(q_most, abs(q0) + abs(q1))
        if q0 == 0.0 and q1 == 0.0:           # the common case: the list's image is the user's
            X[m, 0], X[m, 1] = positions[u, 0], lo[u, 0]
            X[m, 2], X[m, 3] = positions[u, 1], lo[u, 1]
        else:
            vxh, vxl, vyh, vyl = lattice_vector(q0, q1, H, H_lo)
            X[m, 0], X[m, 1] = dd_sub(positions[u, 0], lo[u, 0], vxh, vxl)
            X[m, 2], X[m, 3] = dd_sub(positions[u, 1], lo[u, 1], vyh, vyl)
    k = offset_sc.shape[0]
    O = np.empty((k, 4))
    t_most = 0.0
    for s in range(k):
        fx = offset_sc[s, 0] * H_inv[0, 0] + offset_sc[s, 1] * H_inv[1, 0]
        fy = offset_sc[s, 0] * H_inv[0, 1] + offset_sc[s, 1] * H_inv[1, 1]
        t0 = np.rint(fx)
        t1 = np.rint(fy)
        worst = max(worst, abs(fx - t0), abs(fy - t1))
        t_most = max(t_most, abs(t0) + abs(t1))
        O[s, 0], O[s, 1], O[s, 2], O[s, 3] = lattice_vector(t0, t1, H, H_lo)
    return X, O, worst, t_most + 2.0 * q_most


@inline
def _overlap_run(pairs, X, O, lo, hi, shifted, out, vec):
    """:func:`_overlaps` for entries ``lo..hi`` (``shifted`` a constant: the zero shift's
    entries first, without an image vector)."""
    radius_n = pairs.radius_n
    for p in range(lo, hi):
        i = pairs.i_p[p]
        j = pairs.j_p[p]
        dxh, dxl, dyh, dyl = pair_vector_dd(X, O, i, j, pairs.image_p[p], shifted)
        out[p] = overlap_dd(dxh, dxl, dyh, dyl, radius_n[i], radius_n[j])[1]
        vec[p, 0] = dxh
        vec[p, 1] = dyh


@jit
def _overlaps(pairs, X, O):
    """Every entry's overlap :func:`overlap_dd` and pair vector (its high parts) from the
    double-double discs ``X`` and image vectors ``O`` of :func:`_prepare` (the list's
    order)."""
    m = pairs.i_p.shape[0]
    out = np.empty(m)
    vec = np.empty((m, 2))
    inner = inner_count(pairs.image_p, pairs.offset_sc)
    _overlap_run(pairs, X, O, 0, inner, False, out, vec)
    _overlap_run(pairs, X, O, inner, m, True, out, vec)
    return out, vec


@jit
def overlaps_spread(positions, lo, H, H_lo, *fields):
    """``(overlap_p, vector_pc, worst, turns)``: each entry's overlap and pair vector of
    ``PairView(*fields)`` with the discs at ``positions + lo`` in the user's cell ``H +
    H_lo`` (2x2 each), and :func:`_prepare`'s ``worst`` and ``turns``."""
    pairs = PairView(*fields)
    X, O, worst, turns = _prepare(positions, lo, pairs.x_nc, pairs.order_n, pairs.offset_sc,
                                  H, H_lo)
    overlap_p, vector_pc = _overlaps(pairs, X, O)
    return overlap_p, vector_pc, worst, turns


@jit
def _scan_lo(hi, lo):
    """``(row, column, reach)``: where the first low part is that is not finite (any
    column) or exceeds half an ulp of its high part (x, y; only where the high part is
    finite), else ``(-1, -1)``, and ``reach = 2 max |lo|`` in the plane.  ``ulp(h) = 2**(e - 53)`` for ``|h| = m 2**e``, ``m`` in ``[1/2, 1)``
    (``math.frexp``), and ``2**-1074`` below the normal range."""
    big = 0.0
    for q in range(lo.shape[0]):
        for c in range(lo.shape[1]):
            v = lo[q, c]
            if not math.isfinite(v):
                return q, c, 0.0
            # below half an ulp, h + v rounds to h: the exact test only where it does not
            # (a tie, or a bad low part), which keeps the common case to one sum
            if c < 2 and math.isfinite(hi[q, c]) and hi[q, c] + v != hi[q, c]:
                e = math.frexp(hi[q, c])[1]
                if abs(v) > 0.5 * math.ldexp(1.0, max(e - 53, -1074)):
                    return q, c, 0.0
        big = max(big, lo[q, 0] * lo[q, 0] + lo[q, 1] * lo[q, 1])
    return -1, -1, 2.0 * math.sqrt(big)


# ------------------------------------------------------------ Python entry points
def checked_lo(positions, lo):
    """The low parts ``lo`` of ``positions`` (N x 3 float64), checked.

    Returns ``(lo, reach)``: a float copy, N x 3 (z ignored), finite, with
    ``|lo| <= ulp(hi) / 2`` in x and y (``hi`` the positions), and ``2 max |lo|``
    (in the plane); ValueError (TypeError for a non-numeric array) naming the
    problem and the fix otherwise.
    """
    array = np.asarray(lo)
    if array.dtype.kind not in "iuf":
        raise TypeError(f"positions_lo must be an array of numbers (real, not {array.dtype})")
    lo = np.array(array, dtype=float)
    if lo.shape != positions.shape:
        raise ValueError(f"positions_lo must have shape {positions.shape}, one row per disc "
                         f"like the positions, got {lo.shape}")
    u, c, reach = _scan_lo(positions, lo)
    if u >= 0 and not np.isfinite(lo[u, c]):
        raise ValueError(f"positions_lo[{u}, {c}] is {lo[u, c]}: the low parts must be "
                         "finite (NaN or inf)")
    if u >= 0:
        bound = 0.5 * np.spacing(abs(positions[u, c]))
        raise ValueError(
            f"positions_lo[{u}, {c}] = {lo[u, c]!r} exceeds half an ulp of the position "
            f"{positions[u, c]!r} ({bound!r}): normalise the pair first, e.g. "
            "hi, lo = ase_granular.extended.normalised(hi, lo), and store hi as the "
            "positions (an optimiser that moves the positions in double leaves the low "
            "parts behind: delete them, or move both)")
    return lo, reach


def normalised(hi, lo):
    """``(s, e)`` with ``s + e = hi + lo`` exactly and ``|e| <= ulp(s) / 2`` (numpy arrays).

    :func:`two_sum` elementwise: turns a position and a correction (or any two
    doubles) into the pair the calculator expects.
    """
    hi = np.asarray(hi, dtype=float)
    lo = np.asarray(lo, dtype=float)
    s = hi + lo
    bb = s - hi
    return s, (hi - (s - bb)) + (lo - bb)


def add_displacement(atoms, u):
    """Move ``atoms`` by ``u`` (N x 2 or N x 3, z ignored) in double-double, exactly.

    ``positions + positions_lo + u`` is formed without rounding (:func:`two_sum`
    per coordinate, then :func:`normalised`), and stored back as the high parts
    (``atoms.positions``) and the low parts (``atoms.arrays["positions_lo"]``,
    created as zeros if absent).  The update of a Newton step near jamming: the
    step itself in double, its sum with the positions exact.
    """
    u = np.asarray(u, dtype=float)
    positions = atoms.arrays["positions"]
    lo = atoms.arrays.get("positions_lo")
    lo = np.zeros(positions.shape) if lo is None else np.array(lo, dtype=float)
    hi = positions.copy()
    sh, sl = normalised(hi[:, :2], u[:, :2])          # exact: sh + sl = hi + u
    hh, hl = normalised(sh, sl + lo[:, :2])           # one rounding: u (|sl| + |lo|) <= u ulp
    hi[:, :2] = hh
    lo[:, :2] = hl
    with sigint_deferred():          # both parts or neither, under a Ctrl-C
        atoms.arrays["positions"][:] = hi
        atoms.arrays["positions_lo"] = lo


def deform(atoms, strain):
    """Deform the discs and the in-plane cell by ``I + strain`` in double-double, exactly.

    ``strain`` (2 x 2, rows convention: ``x -> x (I + strain)``, as the cell's
    rows ``H -> H (I + strain)``) may be far below ``eps``: each coordinate
    becomes ``x + x strain`` with the product and the sum in double-double
    (:func:`dd_mul`, :func:`dd_add`), so a strain of ``1e-20`` moves them
    by ``1e-20`` of themselves where ``I + strain`` in double would be ``I``.
    Both parts of the positions (``positions_lo`` created if absent) and of
    the cell (``atoms.info["cell_lo"]``, 3 x 3, created if absent; z untouched)
    are stored.  The affine part of a compression or of a cell step with low
    parts.
    """
    strain = np.asarray(strain, dtype=float)
    if strain.shape != (2, 2) or not np.isfinite(strain).all():
        raise ValueError(f"strain must be a finite 2 x 2 array, got {strain!r}")
    positions = atoms.arrays["positions"]
    lo = atoms.arrays.get("positions_lo")
    lo = np.zeros(positions.shape) if lo is None else lo
    cell = atoms.cell.array.copy()
    cell_lo = np.zeros((3, 3)) if atoms.info.get("cell_lo") is None else \
        np.array(atoms.info["cell_lo"], dtype=float)
    ph, pl = _deformed(positions[:, :2].copy(), np.array(lo[:, :2], dtype=float), strain)
    ch, cl = _deformed(cell[:2, :2].copy(), cell_lo[:2, :2].copy(), strain)
    out_lo = np.zeros(positions.shape)
    out_lo[:, :2] = pl
    cell[:2, :2] = ch
    cell_lo[:2, :2] = cl
    with sigint_deferred():          # all four parts or none, under a Ctrl-C
        atoms.set_cell(cell, scale_atoms=False)
        atoms.arrays["positions"][:, :2] = ph
        atoms.arrays["positions_lo"] = out_lo
        atoms.info["cell_lo"] = cell_lo


@jit
def _deformed(hi, lo, strain):
    """``x (I + strain)`` of the rows ``x = hi + lo`` (N x 2), as ``x + x strain`` in
    double-double, normalised."""
    out_h = np.empty(hi.shape)
    out_l = np.empty(hi.shape)
    for q in range(hi.shape[0]):
        for c in range(2):            # column c: x_c + x e_0c + y e_1c
            ah, al = dd_mul(hi[q, 0], lo[q, 0], strain[0, c], 0.0)
            bh, bl = dd_mul(hi[q, 1], lo[q, 1], strain[1, c], 0.0)
            dh, dl = dd_add(ah, al, bh, bl)
            out_h[q, c], out_l[q, c] = dd_add(hi[q, c], lo[q, c], dh, dl)
    return out_h, out_l


def drop_low_parts(atoms):
    """Delete the low parts of the positions and of the cell, if any: the packing in double
    (each coordinate rounded, up to half an ulp lost)."""
    atoms.arrays.pop("positions_lo", None)
    atoms.info.pop("cell_lo", None)


def snapshot(atoms):
    """Both parts of the positions and of the cell, copied: ``restore(atoms, snapshot)``
    puts them back (a trial move undone)."""
    lo = atoms.arrays.get("positions_lo")
    cell_lo = atoms.info.get("cell_lo")
    return (atoms.positions.copy(), None if lo is None else np.array(lo),
            atoms.cell.array.copy(), None if cell_lo is None else np.array(cell_lo))


def restore(atoms, saved):
    """Put back the positions and the cell, both parts, of a :func:`snapshot`."""
    positions, lo, cell, cell_lo = saved
    with sigint_deferred():
        atoms.set_cell(cell, scale_atoms=False)
        atoms.positions = positions
        for store, key, value in ((atoms.arrays, "positions_lo", lo),
                                  (atoms.info, "cell_lo", cell_lo)):
            if value is None:
                store.pop(key, None)
            else:
                store[key] = value.copy()


#: the cell's low parts where it has none (zeros; never written: numba would compile a
#: second copy of the kernel for a read-only array): :func:`pair_overlaps` skips them
NO_CELL_LO = np.zeros((2, 2))


def checked_cell_lo(cell, cell_lo):
    """The low parts ``cell_lo`` of the in-plane cell ``cell[:2, :2]``, checked: a 2 x 2 float
    copy (:data:`NO_CELL_LO` for None).

    ``cell_lo`` is 3 x 3 like the cell, finite, zero outside the in-plane block
    (the cell's z parts carry no low parts), each in-plane entry at most half an
    ulp of the cell's; ValueError (TypeError for a non-numeric array) naming the
    problem and the fix otherwise.
    """
    if cell_lo is None:
        return NO_CELL_LO
    array = np.asarray(cell_lo)
    if array.dtype.kind not in "iuf":
        raise TypeError(f"atoms.info['cell_lo'] must be an array of numbers (real, not "
                        f"{array.dtype})")
    lo = np.array(array, dtype=float)
    if lo.shape != (3, 3):
        raise ValueError(f"atoms.info['cell_lo'] must be 3 x 3 like the cell, got shape "
                         f"{lo.shape}")
    if not np.isfinite(lo).all():
        raise ValueError("atoms.info['cell_lo'] has NaN or inf: the low parts must be finite")
    if lo[2].any() or lo[:, 2].any():
        raise ValueError("atoms.info['cell_lo'] is nonzero outside its in-plane 2 x 2 block: "
                         "only a1 and a2 in the plane carry low parts; set the rest to 0")
    bound = 0.5 * np.spacing(np.abs(np.asarray(cell, dtype=float)[:2, :2]))
    bad = np.abs(lo[:2, :2]) > bound
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(
            f"atoms.info['cell_lo'][{r}, {c}] = {lo[r, c]!r} exceeds half an ulp of the cell "
            f"entry {cell[r][c]!r} ({bound[r, c]!r}): normalise the pair, e.g. hi, lo = "
            "ase_granular.extended.normalised(hi, lo), and store hi in the cell (a cell "
            "changed in double leaves its low parts behind: delete them, or move both "
            "with ase_granular.extended.deform)")
    return lo[:2, :2].copy()


def pair_overlaps(positions, lo, H, view, H_lo=None):
    """``(overlap_p, vector_pc, cell_reach)``: each entry's overlap and pair vector
    (rounded to double) of ``view`` (a :class:`~ase_granular.neighbours.PairView` of
    ``positions``) with the discs at ``positions + lo`` in the user's in-plane cell
    ``H + H_lo`` (``H_lo`` its low parts, :func:`checked_cell_lo`; default none), and
    ``cell_reach``, a bound on how far ``H_lo`` moves any entry's pair vector.

    The list must hold every pair the low parts can bring into contact (its
    margin above ``2 max |lo| + cell_reach``: the caller's check).  RuntimeError if
    the list's lattice vectors are not integers in ``H``'s basis to within rounding.
    """
    H_lo = NO_CELL_LO if H_lo is None else H_lo
    overlap_p, vector_pc, worst, turns = overlaps_spread(positions, lo, H, H_lo, *view)
    if not worst < 0.25:      # the list's lattice vectors are within rounding of integers
        raise RuntimeError(f"the list's lattice vectors are {worst} away from integers in "
                           "the cell's basis: an internal inconsistency")
    if H_lo is NO_CELL_LO:
        return overlap_p, vector_pc, 0.0
    return overlap_p, vector_pc, 2.0 * turns * float(np.abs(H_lo).max())

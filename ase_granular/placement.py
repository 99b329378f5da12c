"""Where the discs of a neighbour list are: each at the image nearest its place at the build.

Layer: core, under :mod:`ase_granular.neighbours` (whose :class:`NeighbourList
<ase_granular.neighbours.NeighbourList>` calls these at every update and
build).  One pass over the user's discs puts each in Cartesian coordinates at
the periodic image nearest where it was at the build, finds how far it moved
(the reuse bound's ``max |u|``) and copies the positions for the
calculator's change check.  It stays serial under threads: its writes
scatter by the list's order, so two threads share every cache line of the
output, and a threaded pass measured twice the serial time at N = 65536 and
262144 (``docs/performance.md``, "One packing on every core").  Derivation:
``docs/theory.md``, "Wrapping and unwrapped positions".
"""
import numpy as np

from .cell import to_cartesian
from .jit import inline, jit


@inline
def _place(positions, rank, B_inv, B, s_ref, keep, x_ref, w, m, h2, x_out, seen, s_out):
    """Put the discs, in Cartesian coordinates, at the images nearest their build-time ones.

    Per user disc ``i`` (internal number ``k = rank[i]``), user order:
    ``x_ref[i]`` is where the disc was at the build, carried affinely into the
    current cell ``B``, and ``w[i] = m[i] @ B`` the lattice vector from the
    user's periodic image of the disc to the list's (``m`` integers, ``w``
    always formed from them).  If
    ``s_ref`` (the fractional coordinates at the build) is not empty, both
    are computed in this pass instead, ``x_ref[i] = s_ref[i] @ B`` (a new
    cell), and stored only if ``keep``.  The displacement since the build is
    ``u = p_i - w_i - x_ref[i]``.  While ``|u|**2 < h2`` (``h2 < (h/2)**2``,
    ``h`` the smallest spacing of lattice lines, so that no other image is
    nearer) the disc is at ``x_out[k] = p_i - w_i``: no lattice arithmetic.  Otherwise (the
    user wrapped the disc, or it moved far) its image is found,
    ``n = rint(u @ B_inv)``, and kept: ``m_i += n``, ``w_i = m_i @ B``.  So
    wrapping, unwrapped coordinates and box flips never count as motion.

    ``seen`` (N x 3, user order) receives a copy of ``positions`` in the same
    pass.  If ``s_out`` is not empty (0 x 2 means "do not store") it receives
    ``u @ B_inv - n`` (internal order): the list build calls this with
    ``x_ref = w = m = 0`` and ``h2 = 0``, which wraps every disc into
    ``[-1/2, 1/2]`` of the cell and fills ``m``, ``w``.  Reads in the user's
    order and scatters the writes (see the performance notes in the docs).
    Returns the largest ``|u|**2``, or -1.0 if a position (z included) is
    not finite or too large to have a fractional coordinate (``m``, ``w``
    are then unreliable).
    """
    umax2 = 0.0
    finite = True
    keep_s = s_out.shape[0] > 0   # constants where inlined: the branches fold away
    new_cell = s_ref.shape[0] > 0
    # the matrices as locals: the compiler cannot tell they are not aliased
    # by the outputs and would reload them for every disc
    inv = ((B_inv[0, 0], B_inv[0, 1]), (B_inv[1, 0], B_inv[1, 1]))
    cell = ((B[0, 0], B[0, 1]), (B[1, 0], B[1, 1]))
    for i in range(rank.shape[0]):
        px = positions[i, 0]
        py = positions[i, 1]
        pz = positions[i, 2]
        seen[i, 0] = px
        seen[i, 1] = py
        seen[i, 2] = pz
        if new_cell:
            rx, ry = to_cartesian(s_ref[i, 0], s_ref[i, 1], cell)
            wx, wy = to_cartesian(m[i, 0], m[i, 1], cell)
            if keep:
                x_ref[i, 0], x_ref[i, 1] = rx, ry
                w[i, 0], w[i, 1] = wx, wy
        else:
            rx, ry = x_ref[i, 0], x_ref[i, 1]
            wx, wy = w[i, 0], w[i, 1]
        xx = px - wx
        xy = py - wy
        ux = xx - rx
        uy = xy - ry
        r2 = ux * ux + uy * uy
        k = rank[i]
        # 0 * pz is NaN for a non-finite z: such a disc takes the checked path
        if not r2 + 0.0 * pz < h2:
            tx, ty = to_cartesian(ux, uy, inv)
            nx = np.rint(tx)
            ny = np.rint(ty)
            # the image from the integers, not a running float sum: a disc that
            # went far and came back keeps no rounding of its excursion
            mx = m[i, 0] + nx
            my = m[i, 1] + ny
            wx, wy = to_cartesian(mx, my, cell)
            xx = px - wx
            xy = py - wy
            ux = xx - rx
            uy = xy - ry
            r2 = ux * ux + uy * uy
            # NaN or inf in, or too large for the cell, all end as a non-finite r2
            finite &= np.isfinite(r2 + pz)
            m[i, 0] = mx
            m[i, 1] = my
            if keep or not new_cell:
                w[i, 0] = wx
                w[i, 1] = wy
            if keep_s:
                s_out[k, 0] = tx - nx
                s_out[k, 1] = ty - ny
        x_out[k, 0] = xx
        x_out[k, 1] = xy
        umax2 = max(umax2, r2)
    return umax2 if finite else -1.0


@jit
def place_discs(positions, rank, B_inv, B, x_ref, w, m, h2, x_out, seen):
    """:func:`_place` in the cell of ``x_ref`` and ``w``: a move of the discs, the common call."""
    return _place(positions, rank, B_inv, B, x_out[:0], False, x_ref, w, m, h2, x_out, seen,
                  x_out[:0])


@jit
def place_discs_new_cell(positions, rank, B_inv, B, s_ref, keep, x_ref, w, m, h2, x_out, seen):
    """:func:`_place` in a new cell ``B``: ``x_ref = s_ref @ B`` and ``w = m @ B`` are
    computed in the same pass (``s_ref``: fractional coordinates at the build,
    user order) and stored if ``keep`` (wasted when the cell changes at every
    call, as in a shear)."""
    return _place(positions, rank, B_inv, B, s_ref, keep, x_ref, w, m, h2, x_out, seen,
                  x_out[:0])


@jit
def wrap_into_cell(positions, B_inv, B, s_out, x_out, m, w, seen):
    """The build's placement: every disc into ``[-1/2, 1/2]`` of cell ``B``, user order.

    ``s_out`` the fractional and ``x_out`` the Cartesian coordinates there,
    ``m`` and ``w = m @ B`` the lattice shift taking the user's image of each
    disc there (arrays of zeros on input).  Returns as :func:`_place`.
    """
    n = positions.shape[0]
    rank = np.arange(n, dtype=np.uint32)
    return _place(positions, rank, B_inv, B, x_out[:0], False, np.zeros((n, 2)), w, m, 0.0,
                  x_out, seen, s_out)

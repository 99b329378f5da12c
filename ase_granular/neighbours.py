"""The neighbour list of disc pairs, built by matscipy and reused while provably complete.

A build asks ``matscipy.neighbours.neighbour_list`` for every pair (and every
periodic image of a pair, self-images included) closer than
``r_i + r_j + skin`` (per-atom cutoffs ``r_i + skin/2``), in a reduced basis of
the cell, and keeps each physical pair once (a half list with integer shifts,
stored as an index into the few distinct shifts, so that the kernels add
precomputed Cartesian image vectors).
Discs are renumbered internally in a spatial order (bins of the reduced cell,
row by row) so that the pair loop reads memory almost sequentially at any N;
the user's order is restored in the kernels' outputs.

Reuse bound
-----------
Let the list be built with cell ``H0`` (rows = lattice vectors) and fractional
positions ``s0``, and let the current cell, in the same lattice basis, be ``B``
with fractional positions ``s`` (each disc taken at the image nearest its
build-time one).  For an entry ``(i, j, S)`` the pair vector is
``D = (s_j - s_i + S) B`` and at build time ``D0 = (s0_j - s0_i + S) H0``, so

    D - D0 = (u_j - u_i) + D0 E,   u_i = (s_i - s0_i) B,   E = H0^-1 B - I.

A pair absent from the list had ``|D0| >= sigma_ij + skin`` and therefore

    |D| >= |D0| (1 - |E|_2) - 2 max|u| >= (sigma_ij + skin)(1 - |E|_2) - 2 max|u|.

It cannot be in contact (``|D| < sigma_ij``) while

    2 max_i |u_i| + |E|_2 (2 r_max + skin) < skin,

with ``|E|_2`` the spectral norm of the deformation since the build.  Then the
cached list gives exactly the result a fresh build would; otherwise it is
rebuilt.  Pure motion gives the familiar "twice the largest displacement below
the skin"; a shear step of strain ``g`` costs ``|E|_2 ~ g``.  Wrapping discs
back into the cell, unwrapped coordinates and a tilt changed by an integer
(``e -> e +/- 1``, the same lattice) are not motion and cost nothing.
"""
import math

import numba
import numpy as np
from matscipy.neighbours import neighbour_list

from . import kernels
from .cell import deformation_in_basis, inverse_2x2, reduce_lattice


class ListGeometry:
    """Where the discs of a :class:`NeighbourList` are, in the list's terms.

    ``x`` the Cartesian positions (internal order, each disc at the image
    nearest its build-time one), ``B`` the current cell in the list's lattice
    basis (rows), ``B_inv`` its inverse, ``strain`` the spectral norm of the
    deformation since the build, ``offsets = lattice_shifts @ B`` the
    Cartesian image vectors, and ``s = x @ B_inv`` the fractional coordinates
    (computed when first asked for).  For the next update
    (:func:`~ase_granular.kernels.place_discs`), user order: ``x_ref`` the
    build-time positions carried affinely into this cell, ``w`` the lattice
    vectors from the user's images of the discs to the list's, and ``h2`` a
    squared displacement below which a disc cannot have changed image
    (``(0.45 h)**2``, ``h`` the smallest spacing of lattice lines; 0.5 would
    be exact).  While ``new_cell`` is set they are not stored yet: every
    update computes them, and the second update in a cell keeps them
    (``updates`` counts the updates in this cell).  The pair kernels read ``x`` and
    ``offsets``; the arrays are overwritten by the next update of the list,
    so treat them as read-only snapshots.
    """

    __slots__ = ("_s", "B", "B_inv", "strain", "x", "offsets", "x_ref", "w", "h2", "new_cell",
                 "updates")

    def __init__(self, n, B, B_inv, strain, lattice_shifts, x_ref=None, w=None, reuse=None):
        self._s = None
        self.B, self.B_inv, self.strain = B, B_inv, strain
        self.offsets = kernels.cartesian(lattice_shifts, B, np.empty_like(lattice_shifts))
        self.new_cell = x_ref is None
        self.updates = 0
        if reuse is not None and self.new_cell:
            # the arrays of the previous geometry (same list): at large N fresh
            # ones would cost a page fault per 4 kB at every change of the cell
            self.x, self.x_ref, self.w = reuse.x, reuse.x_ref, reuse.w
        else:
            self.x = np.empty((n, 2))
            self.x_ref = np.empty((n, 2)) if x_ref is None else x_ref
            self.w = np.empty((n, 2)) if w is None else w
        area = abs(B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0])
        spacing = area / max(math.hypot(B[0, 0], B[0, 1]), math.hypot(B[1, 0], B[1, 1]))
        self.h2 = (0.45 * spacing) ** 2

    @property
    def s(self):
        if self._s is None:
            self._s = kernels.cartesian(self.x, self.B_inv, np.empty_like(self.x))
        return self._s


class NeighbourList:
    """Half list ``(pi, pj, image)`` over internal disc numbers, for one set of radii.

    Entry ``p`` pairs internal discs ``pi[p]`` and ``pj[p]`` through the
    integer lattice shift ``lattice_shifts[image[p]]`` (in the list's basis;
    ``shifts`` gives it per entry).  ``update(positions, H)`` brings the list
    up to date and returns the :class:`ListGeometry` of the discs;
    ``pairs(geometry)`` is the argument tuple the pair kernels take before
    ``k, alpha``.  ``order[k]`` is the user's index of internal disc ``k``
    (``rank`` the inverse permutation); ``radii`` and ``s_build`` (fractional
    coordinates at the build) are in internal order; ``build_cell`` is the
    (reduced) cell of the build, ``build_cell_inv`` its inverse, and ``reach``
    the longest listed distance ``2 r_max + skin``.  ``builds`` counts the
    matscipy calls.  ``positions`` is a copy of the positions of the last
    update, made in the same pass (the calculator's snapshot for change
    detection).
    """

    def __init__(self, user_radii, skin):
        self.user_radii = user_radii
        self.skin = float(skin)
        self.reach = 2.0 * float(user_radii.max()) + self.skin  # longest listed pair
        self.builds = 0
        self.pi = self.pj = self.image = self.lattice_shifts = None
        self.order = self.rank = np.arange(len(user_radii), dtype=np.uint32)
        self.radii = user_radii
        self.build_cell = self.build_cell_inv = None
        self.s_build = None
        self._s_build_user = self._wraps = None
        self.geometry = None      # of the last update
        self.positions = None     # the positions (N x 3, user order) of the last update

    @property
    def shifts(self):
        """The integer lattice shift of every entry (M x 2 floats, the list's basis)."""
        return self.lattice_shifts[self.image]

    def pairs(self, geometry):
        """``(pi, pj, image, offsets, x, radii)``: the kernels' arguments before ``k, alpha``."""
        return self.pi, self.pj, self.image, geometry.offsets, geometry.x, self.radii

    def update(self, positions, H, same_cell=False):
        """Reuse the list if the bound allows it, else rebuild; return the geometry.

        ``same_cell=True`` promises that ``H`` equals the cell of the last
        update, which skips the deformation step.
        """
        if self.pi is not None:
            geo = self.geometry if same_cell and self.geometry is not None else self._deformed(H)
            if geo is not None:
                geo._s = None      # s is derived from x when asked for
                if geo.new_cell:
                    # computed at every update in this cell, kept from the second on
                    keep = geo.updates > 0
                    umax2 = kernels.place_discs_new_cell(
                        positions, self.rank, geo.B_inv, geo.B, self._s_build_user, keep,
                        geo.x_ref, geo.w, self._wraps, geo.h2, geo.x, self.positions)
                    geo.new_cell = not keep
                    geo.updates += 1
                else:
                    umax2 = kernels.place_discs(positions, self.rank, geo.B_inv, geo.B, geo.x_ref,
                                                geo.w, self._wraps, geo.h2, geo.x, self.positions)
                if umax2 < 0.0:
                    # the arrays hold part of a bad update: the next one rebuilds
                    self.geometry = self.pi = None
                    _check_finite(umax2)
                if _within_reuse_bound(umax2, geo.strain, self.reach, self.skin):
                    self.geometry = geo
                    return geo
        return self._build(positions, H)

    def _deformed(self, H):
        """The geometry for cell ``H`` in the list's basis, or None if past the bound."""
        B, B_inv = np.empty((2, 2)), np.empty((2, 2))
        strain = deformation_in_basis(self.build_cell, self.build_cell_inv, H, B, B_inv)
        if not (0.0 <= strain and _within_reuse_bound(0.0, strain, self.reach, self.skin)):
            return None
        return ListGeometry(len(self.order), B, B_inv, strain, self.lattice_shifts,
                            reuse=self.geometry)

    def _build(self, positions, H):
        n = len(positions)
        self.geometry = self.pi = self._s_build_user = self._wraps = None   # free them first
        _, Hr = reduce_lattice(H)
        Hr_inv = inverse_2x2(Hr)
        s, x, seen = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 3))
        m, w = np.zeros((n, 2)), np.zeros((n, 2))
        _check_finite(kernels.wrap_into_cell(positions, Hr_inv, Hr, s, x, m, w, seen))
        order, rank, radii, xyz, cutoff = _spatial_order(s, x, self.user_radii, 0.5 * self.skin,
                                                         *_bins(Hr, n))
        cell = np.zeros((3, 3))
        cell[:2, :2] = Hr
        cell[2, 2] = 1.0
        i, j, S = neighbour_list("ijS", positions=xyz, cell=cell, pbc=[True, True, False],
                                 cutoff=cutoff)
        del xyz, cutoff
        self.pi, self.pj, self.image, self.lattice_shifts = _half_list(i, j, S)
        del i, j, S    # before the arrays below: they set the peak memory
        self.order, self.rank = order, rank
        self.radii = radii
        self.build_cell, self.build_cell_inv = Hr, Hr_inv
        self._s_build_user = s   # fractional coordinates at the build, user order
        self._wraps = m          # lattice shifts from the user's images, user order
        geo = ListGeometry(n, Hr, Hr_inv, 0.0, self.lattice_shifts, x_ref=x, w=w)  # user order
        self.s_build = geo._s = _in_order(s, x, order, geo.x)   # both read-only
        self.geometry = geo
        self.positions = seen
        self.builds += 1
        return geo

    def user_pairs(self):
        """``(i, j, shifts)`` in the user's disc numbering, shifts in the list's basis."""
        return self.order[self.pi], self.order[self.pj], self.shifts


@numba.njit(cache=True)
def half_list_mask(i, j, S):
    """Which entries of matscipy's full list (both directions) to keep: each pair once.

    Keeps ``i < j``, and of the two self-image entries ``(i, i, +S)`` and
    ``(i, i, -S)`` the one with ``S`` lexicographically positive.
    """
    keep = np.empty(i.shape[0], dtype=np.bool_)
    for p in range(i.shape[0]):   # & and |, not `and`/`or`: no branches on random data
        keep[p] = (i[p] < j[p]) | ((i[p] == j[p]) & ((S[p, 0] > 0) | ((S[p, 0] == 0) & (S[p, 1] > 0))))
    return keep


@numba.njit(cache=True)
def _half_list(i, j, S):
    """The entries :func:`half_list_mask` keeps, as ``(pi, pj, image, lattice_shifts)``.

    ``lattice_shifts`` (K x 2 floats) are the distinct shifts of the kept
    entries, the zero shift first (always present) and the others sorted;
    ``image`` is the index of each entry's shift.  The entries of the zero
    shift come first (the kernels loop over them without image vectors, see
    :func:`~ase_granular.kernels.inner_count`), each part in matscipy's order.
    Indices are uint32.  Branch-free: about half the entries are kept, in no
    pattern a branch predictor could learn.
    """
    keep = half_list_mask(i, j, S)
    total = i.shape[0]
    lo0 = lo1 = hi0 = hi1 = 0
    for p in range(total):       # bounds over all entries: the full list is symmetric
        lo0, hi0 = min(lo0, S[p, 0]), max(hi0, S[p, 0])
        lo1, hi1 = min(lo1, S[p, 1]), max(hi1, S[p, 1])
    span1 = hi1 - lo1 + 1
    zero = -lo0 * span1 - lo1    # the code of the zero shift
    used = np.zeros((hi0 - lo0 + 1) * span1, dtype=np.int64)   # dense table of shifts
    code = np.empty(total, dtype=np.int64)
    m = 0
    m_zero = 0
    for p in range(total):
        code[p] = (S[p, 0] - lo0) * span1 + S[p, 1] - lo1
        used[code[p]] |= keep[p]
        m += keep[p]
        m_zero += keep[p] & (code[p] == zero)
    used[zero] = 1
    n_shifts = 1
    for c in range(used.shape[0]):
        if used[c] and c != zero:
            used[c] = n_shifts + 1       # 1 + the shift's index
            n_shifts += 1
    lattice_shifts = np.zeros((n_shifts, 2))
    for c in range(used.shape[0]):
        if used[c] and c != zero:
            lattice_shifts[used[c] - 1, 0] = c // span1 + lo0
            lattice_shifts[used[c] - 1, 1] = c % span1 + lo1
    # unsigned: the kernels then index without numba's negative-index wraparound;
    # one spare slot, m, takes the unconditional writes of dropped entries at the end
    pi = np.empty(m + 1, dtype=np.uint32)
    pj = np.empty(m + 1, dtype=np.uint32)
    image = np.empty(m + 1, dtype=np.uint32)
    # two branch-free passes: the zero-shift entries into slots 0.., the others
    # into m_zero..; each pass overwrites the slot of an entry it drops, and the
    # second pass rewrites the one slot (m_zero) the first may have spoilt
    q = 0
    for p in range(total):
        pi[q] = i[p]
        pj[q] = j[p]
        image[q] = 0
        q += keep[p] & (code[p] == zero)
    for p in range(total):
        pi[q] = i[p]
        pj[q] = j[p]
        image[q] = max(used[code[p]] - 1, 0)
        q += keep[p] & (code[p] != zero)
    return pi[:m], pj[:m], image[:m], lattice_shifts


@numba.njit(cache=True)
def within_reuse_bound(umax2, strain, reach, skin):
    """The reuse bound: ``2 max|u| + |E|_2 (2 r_max + skin) < skin``.

    ``umax2`` is the largest squared displacement since the build, ``strain``
    the spectral norm of the cell deformation since the build, ``reach`` the
    longest listed pair distance ``2 r_max + skin``.
    """
    return 2.0 * math.sqrt(umax2) + strain * reach < skin


_within_reuse_bound = within_reuse_bound.py_func   # from Python: no dispatch cost


def _bins(H, n, per_bin=4.0):
    """Bins ``(n1, n2)`` along the two lattice vectors of ``H``, about ``per_bin`` discs each."""
    area = abs(H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    side = np.sqrt(per_bin * area / n)
    len1 = np.hypot(H[0, 0], H[0, 1])
    return max(1, int(len1 / side)), max(1, int(area / len1 / side))


@numba.njit(cache=True)
def _spatial_order(s, x, user_radii, half_skin, n1, n2):
    """Disc order by bins, row by row in the reduced cell (a stable counting sort).

    ``s`` in [-1/2, 1/2] (user order), ``x`` the Cartesian positions.  Returns
    ``(order, rank, radii, xyz, cutoff)``: the permutation (uint32) and its
    inverse, then radii, matscipy's input positions (z = 0) and cutoffs
    ``r + skin/2``, all in the new order.
    """
    n = s.shape[0]
    start = np.zeros(n1 * n2 + 1, dtype=np.int64)
    b = np.empty(n, dtype=np.int64)
    for q in range(n):
        b1 = min(max(int((s[q, 0] + 0.5) * n1), 0), n1 - 1)   # clamped: memory-safe
        b2 = min(max(int((s[q, 1] + 0.5) * n2), 0), n2 - 1)
        b[q] = b2 * n1 + b1
        start[b[q] + 1] += 1
    for c in range(n1 * n2):
        start[c + 1] += start[c]
    order = np.empty(n, dtype=np.uint32)
    rank = np.empty(n, dtype=np.uint32)
    for q in range(n):
        k = start[b[q]]
        start[b[q]] = k + 1
        order[k] = q
        rank[q] = k
    radii = np.empty(n)
    cutoff = np.empty(n)
    xyz = np.zeros((n, 3))
    for k in range(n):
        q = order[k]
        radii[k] = user_radii[q]
        cutoff[k] = user_radii[q] + half_skin
        xyz[k, 0], xyz[k, 1] = x[q, 0], x[q, 1]
    return order, rank, radii, xyz, cutoff


@numba.njit(cache=True)
def _in_order(s, x, order, x_out):
    """``x[order]`` into ``x_out``; returns ``s[order]``."""
    s0 = np.empty_like(s)
    for k in range(order.shape[0]):
        q = order[k]
        s0[k, 0] = s[q, 0]
        s0[k, 1] = s[q, 1]
        x_out[k, 0] = x[q, 0]
        x_out[k, 1] = x[q, 1]
    return s0


def _check_finite(umax2):
    if umax2 < 0.0:
        raise ValueError("positions contain NaN or inf (or values too large for the cell)")

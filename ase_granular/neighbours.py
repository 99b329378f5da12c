"""The neighbour list of disc pairs, built by matscipy and reused while provably complete.

Layer: core, between the calculator and the kernels.  A build asks
``matscipy.neighbours.neighbour_list`` for every pair, and every periodic
image of a pair (self-images included), closer than ``r_i + r_j + skin``
(per-atom cutoffs ``r_i + skin/2``) in a reduced basis of the cell, and keeps
each physical pair once: a half list of ``(i, j, S)`` with integer shifts,
stored as an index into the few distinct shifts, the zero shift first.
Discs are renumbered internally in a spatial order; :class:`PairView`
carries both orders and the suffix convention of the array names.

Promise: a reused list gives exactly what a fresh build would.  It is reused
while ``2 max|u| + |E|_2 (2 r_max + skin) < skin`` (``u`` the discs' motion
since the build in the current cell, ``E = H0^-1 B - I`` the cell's
deformation since the build, ``|E|_2`` its spectral norm), and rebuilt
otherwise.  Wrapping, unwrapped coordinates and a tilt changed by an integer
(a box flip) are not motion and cost nothing.  Derivation: ``docs/theory.md``,
sections "The list-reuse bound", "Wrapping and unwrapped positions" and
"Tilt reduction (Lees-Edwards)".
"""
import math
from typing import NamedTuple

import numpy as np
from matscipy.neighbours import neighbour_list

from .cell import (cartesian, check_cell_against_discs, deformation_in_basis,
                   deformation_norm, inverse_2x2, planar_area, reduce_lattice)
from .jit import inline, jit
from .placement import place_discs, place_discs_new_cell, wrap_into_cell
from .threads import split_list

#: the :attr:`PairView.overlap_p` and ``vector_pc`` of a view whose kernels form the pair
#: vectors and overlaps themselves
NO_OVERLAPS = np.zeros(0)
NO_OVERLAPS.flags.writeable = False
NO_VECTORS = np.zeros((0, 2))
NO_VECTORS.flags.writeable = False


class PairView(NamedTuple):
    """The current pairs, read-only: what every pair kernel takes.

    Array names carry their rows in a suffix, written down once here:

    - ``_p``: one row per list entry (a pair, or a disc and an image of a disc);
    - ``_n``: one row per disc in the list's internal (spatial) order;
    - ``_u``: one row per disc in the user's (Atoms) order;
    - ``_s``: one row per distinct lattice shift of the list;
    - ``_c``: the in-plane Cartesian components (x, y).

    Entry ``p`` is the vector from disc ``i_p[p]`` to the image
    ``shift_sc[image_p[p]]`` of disc ``j_p[p]``:

        D = x_nc[j] - x_nc[i] + offset_sc[image_p[p]],   offset_sc = shift_sc @ cell

    exact in the current cell however strained (no minimum image).  The
    entries of the zero shift come first and ``shift_sc[0] = (0, 0)``.  Every
    physical pair is listed once (a half list); every pair closer than
    ``r_i + r_j`` is listed.  ``order_n[n]`` is the user index of internal
    disc ``n``, ``rank_u[u]`` the internal index of user disc ``u``.  ``k`` and
    ``alpha`` are the contact law's parameters (:mod:`ase_granular.contact`).
    ``overlap_p`` and ``vector_pc`` are empty (each kernel forms ``D`` as
    above and ``delta = r_i + r_j - |D|``) or hold every entry's overlap and
    pair vector, computed more accurately than the positions ``x_nc`` allow
    (from positions in double-double, :mod:`ase_granular.extended`: ``D`` to
    within half an ulp of itself, ``delta`` to a few ulps of itself); the
    kernels then take both from them
    (:func:`ase_granular.kernels.entry_geometry`).
    ``cell`` is the current in-plane cell in the list's lattice basis (rows;
    the same lattice as the user's cell).  The arrays are read-only views of
    the list's own, valid until the next update of the list.
    """

    i_p: np.ndarray          # uint32
    j_p: np.ndarray          # uint32
    image_p: np.ndarray      # uint32 index into shift_sc / offset_sc
    shift_sc: np.ndarray     # integer lattice shifts (as floats), list basis
    offset_sc: np.ndarray    # Cartesian image vectors in the current cell
    x_nc: np.ndarray         # positions, each disc at its list image
    radius_n: np.ndarray
    cell: np.ndarray         # 2x2
    k: float
    alpha: float
    order_n: np.ndarray      # uint32
    rank_u: np.ndarray       # uint32
    overlap_p: np.ndarray    # float: empty, or each entry's overlap in extended precision
    vector_pc: np.ndarray    # float, M x 2 or empty: each entry's D, rounded from extended

    def user_pairs(self):
        """``(i_p, j_p)`` of every entry in the user's disc numbering."""
        return self.order_n[self.i_p], self.order_n[self.j_p]

    def branch_vectors(self):
        """``D`` of every entry (M x 2): from disc ``i`` to the image of disc ``j`` (a copy of
        ``vector_pc`` where the view carries pair vectors)."""
        if len(self.vector_pc):
            return self.vector_pc.copy()
        return self.x_nc[self.j_p] - self.x_nc[self.i_p] + self.offset_sc[self.image_p]


class ReuseBound(NamedTuple):
    """What a compiled minimiser needs to ask whether the list is still complete.

    ``s_build_nc`` fractional coordinates at the build (internal order),
    ``cell_inv`` the inverse of the build's cell, ``reach = 2 r_max + skin``
    the longest listed distance, ``skin`` the Verlet skin.  Ask with
    :func:`strain_since_build` and :func:`still_complete`; do not re-derive
    the bound.
    """

    s_build_nc: np.ndarray
    cell_inv: np.ndarray
    reach: float
    skin: float


@inline
def strain_since_build(bound, B):
    """``|H0^-1 B - I|_2``: the deformation of cell ``B`` (list basis) since the build."""
    return deformation_norm(bound.cell_inv, B)


@inline
def still_complete(bound, umax2, strain):
    """The reuse bound ``2 max|u| + |E|_2 (2 r_max + skin) < skin``
    (``docs/theory.md``, "The list-reuse bound").

    ``umax2`` is the largest squared displacement of a disc since the build
    (in the current cell, each disc at its list image), ``strain`` the
    :func:`strain_since_build`.
    """
    return within_reuse_bound(umax2, strain, bound.reach, bound.skin)


class _Geometry:
    """Where the discs of a :class:`NeighbourList` are in the current cell: private.

    ``x`` the Cartesian positions (internal order, each disc at the image
    nearest its build-time one), ``B`` the current cell in the list's lattice
    basis (rows), ``B_inv`` its inverse, ``strain`` the spectral norm of the
    deformation since the build, ``offsets = lattice_shifts @ B`` the
    Cartesian image vectors.  For the next update (:func:`_place`), user
    order: ``x_ref`` the build-time positions carried affinely into this
    cell, ``w`` the lattice vectors from the user's images of the discs to
    the list's, and ``h2`` a squared displacement below which a disc cannot
    have changed image (``(0.45 h)**2``, ``h`` the smallest spacing of
    lattice lines; 0.5 would be exact).  While ``new_cell`` is set they are
    not stored yet: every update computes them, and the second update in a
    cell keeps them (``updates`` counts the updates in this cell).
    """

    __slots__ = ("B", "B_inv", "strain", "x", "offsets", "x_ref", "w", "h2", "new_cell",
                 "updates", "view")

    def __init__(self, n, B, B_inv, strain, lattice_shifts, x_ref=None, w=None, reuse=None):
        self.B, self.B_inv, self.strain = B, B_inv, strain
        self.offsets = cartesian(lattice_shifts, B, np.empty_like(lattice_shifts))
        self.new_cell = x_ref is None
        self.updates = 0
        self.view = None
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

    # A copy (pickle, copy.deepcopy, cloudpickle, a spawned process) copies each array
    # on its own: a read-only *view* of ``x`` would become an independent array, frozen,
    # while the copied list goes on updating its own ``x``.  So the view, derived data,
    # is never copied: the copy makes its own on first use.
    def __getstate__(self):
        state = {name: getattr(self, name) for name in self.__slots__}
        state["view"] = None
        return state

    def __setstate__(self, state):
        for name, value in state.items():
            setattr(self, name, value)


def _read_only(a):
    v = a.view()
    v.flags.writeable = False
    return v


def default_skin(radii):
    """The default Verlet skin of a list: 0.2 times the mean disc diameter (``docs/theory.md``,
    "The list-reuse bound")."""
    return 0.4 * float(np.mean(radii))


class NeighbourList:
    """Half list of disc pairs for one set of radii, reused while provably complete.

    ``update(positions, H, snapshot)`` brings the list up to date for the
    positions (N x 3, user order) and in-plane cell ``H`` and returns the
    :class:`PairView`; ``view`` is the view of the last update.
    ``is_complete(positions, H)`` answers, without changing anything,
    whether the list still holds every contact there;
    ``reuse_bound`` gives compiled minimisers the same answer
    (:func:`still_complete`).  ``builds`` counts the matscipy calls, and
    ``order``/``rank`` are the maps between internal and user order
    (``order[n]`` user index of internal disc ``n``).
    """

    def __init__(self, user_radii, skin):
        self.user_radii = user_radii
        self.skin = float(skin)
        self.reach = 2.0 * float(user_radii.max()) + self.skin  # longest listed pair
        self.builds = 0
        #: the completeness margin of the last update (:meth:`margin` at its positions and
        #: cell, from the same placement of the discs): ``skin`` after a build
        self.last_margin = -np.inf
        self._pi = self._pj = self._image = self.lattice_shifts = None
        self.order = self.rank = np.arange(len(user_radii), dtype=np.uint32)
        self._radii = user_radii
        self._cell = self._cell_inv = None        # the (reduced) cell of the build
        self._s_build = None                      # fractional coordinates at the build
        self._s_build_user = self._wraps = None
        self._geometry = None      # of the last update
        self._plans = {}           # ChunkPlan of the build, per chunk count

    # ---------------------------------------------------------------- public
    @property
    def view(self):
        """The :class:`PairView` of the last update (None before the first)."""
        geo = self._geometry
        return None if geo is None else self._view(geo)

    @property
    def n_pairs(self):
        """Number of list entries."""
        return 0 if self._pi is None else len(self._pi)

    @property
    def reuse_bound(self):
        """The :class:`ReuseBound` of the current build."""
        return ReuseBound(_read_only(self._s_build), self._cell_inv, self.reach, self.skin)

    def chunk_plan(self, chunks):
        """The :class:`~ase_granular.threads.ChunkPlan` of the current build for ``chunks``
        threads (:func:`~ase_granular.threads.split_list`), computed once per build."""
        plan = self._plans.get(chunks)
        if plan is None:
            inner = len(self._image) - np.count_nonzero(self._image)
            plan = self._plans[chunks] = split_list(self._pi, self._pj, inner, len(self.order),
                                                    chunks)
        return plan

    def update(self, positions, H, snapshot, same_cell=False):
        """Reuse the list if the bound allows it, else rebuild; return the :class:`PairView`.

        ``snapshot`` (N x 3, the caller's) receives a copy of ``positions`` in
        the same pass (change detection for the calculator).
        ``same_cell=True`` promises that ``H`` equals the cell of the last
        update, which skips the deformation step.
        """
        if self._pi is not None:
            geo = self._geometry if same_cell and self._geometry is not None else \
                self._deformed(H)
            if geo is not None:
                if geo.new_cell:
                    # computed at every update in this cell, kept from the second on
                    keep = geo.updates > 0
                    umax2 = place_discs_new_cell(
                        positions, self.rank, geo.B_inv, geo.B, self._s_build_user, keep,
                        geo.x_ref, geo.w, self._wraps, geo.h2, geo.x, snapshot)
                    geo.new_cell = not keep
                    geo.updates += 1
                else:
                    # serial under threads too (placement.py: its scattered writes)
                    umax2 = place_discs(positions, self.rank, geo.B_inv, geo.B, geo.x_ref,
                                        geo.w, self._wraps, geo.h2, geo.x, snapshot)
                if umax2 < 0.0:
                    # the arrays hold part of a bad update: the next one rebuilds
                    self._geometry = self._pi = None
                    _check_finite(umax2)
                if _within_reuse_bound(umax2, geo.strain, self.reach, self.skin):
                    self._geometry = geo
                    self.last_margin = float(_reuse_margin(umax2, geo.strain, self.reach,
                                                           self.skin))
                    return self._view(geo)
        return self.rebuild(positions, H, snapshot)

    def is_complete(self, positions, H):
        """Whether the list still holds every pair in contact at ``positions`` in cell ``H``.

        The reuse bound, evaluated without touching the list (a scratch
        placement of the discs).  False before the first build.
        """
        return self.margin(positions, H) > 0.0

    def margin(self, positions, H):
        """How far beyond contact the list is complete at ``positions`` in cell ``H``.

        ``skin - (2 max|u| + |E|_2 (2 r_max + skin))``, the reuse bound's slack:
        every pair image closer than ``r_i + r_j + margin`` is listed (a pair at
        that distance now was within ``r_i + r_j + skin`` at the build,
        ``docs/theory.md``, "The list-reuse bound").  The list holds every
        contact while the margin is positive; ``-inf`` before the first build
        or where the placement fails.  Nothing is changed.
        """
        if self._pi is None or self._geometry is None:
            return -np.inf
        B, B_inv = np.empty((2, 2)), np.empty((2, 2))
        strain = deformation_in_basis(self._cell, self._cell_inv, np.asarray(H, float), B,
                                      B_inv)
        if not 0.0 <= strain:
            return -np.inf
        n = len(self.order)
        x = cartesian(self._s_build_user, B, np.empty((n, 2)))
        w = cartesian(self._wraps, B, np.empty((n, 2)))
        umax2 = place_discs(np.asarray(positions, float), self.rank, B_inv, B, x, w,
                            self._wraps.copy(), 0.0, np.empty((n, 2)), np.empty((n, 3)))
        if not umax2 >= 0.0:
            return -np.inf
        return float(_reuse_margin(umax2, strain, self.reach, self.skin))

    def rebuild(self, positions, H, snapshot):
        """A new list from matscipy for ``positions`` in cell ``H``; return the view.

        ``snapshot`` as in :meth:`update`.
        """
        n = len(positions)
        self._geometry = self._pi = self._s_build_user = self._wraps = None   # free them first
        self._plans = {}
        H = np.asarray(H, dtype=float)
        # the user's basis first (no reduction yet: it bounds the counts from below),
        # then the reduced one
        check_cell_against_discs(self.user_radii, self.skin, self.reach, H, reduced=False)
        _, Hr = reduce_lattice(H)
        check_cell_against_discs(self.user_radii, self.skin, self.reach, Hr, reduced=True)
        Hr_inv = inverse_2x2(Hr)
        s, x = np.empty((n, 2)), np.empty((n, 2))
        m, w = np.zeros((n, 2)), np.zeros((n, 2))
        _check_finite(wrap_into_cell(positions, Hr_inv, Hr, s, x, m, w, snapshot))
        order, rank, radii, xyz, cutoff = _spatial_order(s, x, self.user_radii, 0.5 * self.skin,
                                                         *_bins(Hr, n))
        # matscipy sees lengths in a unit of about one cutoff, a power of two (exact),
        # so that its bins and its z extent (1) fit the discs at any length scale
        unit = np.ldexp(1.0, int(np.frexp(float(cutoff.mean()))[1]))
        cell = np.zeros((3, 3))
        cell[:2, :2] = Hr / unit
        cell[2, 2] = 1.0
        xyz /= unit
        cutoff /= unit
        # matscipy bins by its largest cutoff: in a dilute or long cell that is far more
        # bins than discs (memory A / cutoff^2); padded cutoffs bound them by about 4 N,
        # and the pairs beyond the true cutoffs are dropped again
        pad = max(0.0, math.sqrt(abs(np.linalg.det(cell[:2, :2])) / (4.0 * n)) - cutoff.max())
        i, j, S = neighbour_list("ijS", positions=xyz, cell=cell, pbc=[True, True, False],
                                 cutoff=cutoff + pad)
        if pad > 0.0:
            keep = _within_cutoffs(i, j, S, xyz, cell, cutoff)
            i, j, S = i[keep], j[keep], S[keep]
        del xyz, cutoff
        self._pi, self._pj, self._image, self.lattice_shifts = _half_list(i, j, S)
        del i, j, S    # before the arrays below: they set the peak memory
        self.order, self.rank = order, rank
        self._radii = radii
        self._cell, self._cell_inv = Hr, Hr_inv
        self._s_build_user = s   # fractional coordinates at the build, user order
        self._wraps = m          # lattice shifts from the user's images, user order
        geo = _Geometry(n, Hr, Hr_inv, 0.0, self.lattice_shifts, x_ref=x, w=w)  # user order
        self._s_build = _in_order(s, x, order, geo.x)
        self._geometry = geo
        self.builds += 1
        self.last_margin = self.skin
        return self._view(geo)

    def user_pairs(self):
        """``(i, j, shifts)`` in the user's disc numbering, shifts in the list's basis."""
        return self.order[self._pi], self.order[self._pj], self.lattice_shifts[self._image]

    # ---------------------------------------------------------------- private
    def _view(self, geo):
        if geo.view is None:
            geo.view = PairView(_read_only(self._pi), _read_only(self._pj),
                                _read_only(self._image), _read_only(self.lattice_shifts),
                                _read_only(geo.offsets), _read_only(geo.x),
                                _read_only(self._radii), _read_only(geo.B), 0.0, 0.0,
                                _read_only(self.order), _read_only(self.rank), NO_OVERLAPS,
                                NO_VECTORS)
        return geo.view

    def _deformed(self, H):
        """The geometry for cell ``H`` in the list's basis, or None if past the bound."""
        B, B_inv = np.empty((2, 2)), np.empty((2, 2))
        strain = deformation_in_basis(self._cell, self._cell_inv, H, B, B_inv)
        if not (0.0 <= strain and _within_reuse_bound(0.0, strain, self.reach, self.skin)):
            return None
        return _Geometry(len(self.order), B, B_inv, strain, self.lattice_shifts,
                         reuse=self._geometry)


# ------------------------------------------------------------------ building
@jit
def half_list_mask(i, j, S):
    """Which entries of matscipy's full list (both directions) to keep: each pair once.

    Keeps ``i < j``, and of the two self-image entries ``(i, i, +S)`` and
    ``(i, i, -S)`` the one with ``S`` lexicographically positive.
    """
    keep = np.empty(i.shape[0], dtype=np.bool_)
    for p in range(i.shape[0]):   # & and |, not `and`/`or`: no branches on random data
        keep[p] = (i[p] < j[p]) | ((i[p] == j[p]) & ((S[p, 0] > 0) | ((S[p, 0] == 0) & (S[p, 1] > 0))))
    return keep


@jit
def _within_cutoffs(i, j, S, xyz, cell, cutoff):
    """Which of matscipy's entries ``(i, j, S)`` are closer than ``cutoff[i] + cutoff[j]``
    (with a margin of 1e-12 for rounding: a superset of the list is harmless)."""
    keep = np.empty(i.shape[0], dtype=np.bool_)
    for p in range(i.shape[0]):
        a, b = i[p], j[p]
        dx = xyz[b, 0] - xyz[a, 0] + S[p, 0] * cell[0, 0] + S[p, 1] * cell[1, 0]
        dy = xyz[b, 1] - xyz[a, 1] + S[p, 0] * cell[0, 1] + S[p, 1] * cell[1, 1]
        c = cutoff[a] + cutoff[b]
        keep[p] = dx * dx + dy * dy < c * c * (1.0 + 1e-12)
    return keep


@jit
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


@jit
def reuse_margin(umax2, strain, reach, skin):
    """The reuse bound's slack, ``skin - (2 max|u| + |E|_2 (2 r_max + skin))``.

    ``umax2`` is the largest squared displacement since the build, ``strain``
    the spectral norm of the cell deformation since the build, ``reach`` the
    longest listed pair distance ``2 r_max + skin``.  Every pair image
    closer than ``r_i + r_j + margin`` is listed.
    """
    return skin - (2.0 * math.sqrt(umax2) + strain * reach)


@jit
def within_reuse_bound(umax2, strain, reach, skin):
    """The reuse bound: ``2 max|u| + |E|_2 (2 r_max + skin) < skin`` (a positive
    :func:`reuse_margin`; for finite numbers ``a < b`` exactly when ``b - a > 0``)."""
    return reuse_margin(umax2, strain, reach, skin) > 0.0


_within_reuse_bound = within_reuse_bound.py_func   # from Python: no dispatch cost
_reuse_margin = reuse_margin.py_func


def _bins(H, n, per_bin=4.0):
    """Bins ``(n1, n2)`` along the two lattice vectors of ``H``, about ``per_bin`` discs each;
    each count in ``[1, n]``, so the sort's memory is ``O(n)`` for any cell shape."""
    area = planar_area(H)
    side = math.sqrt(per_bin * area / n)
    len1 = math.hypot(H[0, 0], H[0, 1])
    return (int(min(max(len1 / side, 1.0), n)),
            int(min(max(area / len1 / side, 1.0), n)))


@jit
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


@jit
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


@inline
def moved(pairs, x_nc, offset_sc, cell):
    """The same list entries with other positions, image vectors and cell.

    For compiled minimisers that move the discs (and the cell) between
    kernel calls on their own copies of ``x_nc`` and ``offset_sc``; the
    overlaps of ``pairs`` belong to its positions, so the moved view has none.
    """
    return PairView(pairs.i_p, pairs.j_p, pairs.image_p, pairs.shift_sc, offset_sc, x_nc,
                    pairs.radius_n, cell, pairs.k, pairs.alpha, pairs.order_n, pairs.rank_u,
                    pairs.overlap_p[:0], pairs.vector_pc[:0])

"""The neighbour list of disc pairs, built by matscipy and reused while provably complete.

A build asks ``matscipy.neighbours.neighbour_list`` for every pair (and every
periodic image of a pair, self-images included) closer than
``r_i + r_j + skin`` (per-atom cutoffs ``r_i + skin/2``), in a reduced basis of
the cell, and keeps each physical pair once (a half list with integer shifts).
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
import numba
import numpy as np
from matscipy.neighbours import neighbour_list

from . import kernels
from .cell import deformation_in_basis, reduce_lattice


class NeighbourList:
    """Half list ``(pi, pj, shifts)`` over internal disc numbers, for one set of radii.

    ``update(positions, H)`` brings the list up to date and returns ``(s, B)``:
    the internal fractional coordinates and the cell in the list's basis.
    ``order[k]`` is the user's index of internal disc ``k`` (``rank`` the
    inverse permutation); ``radii`` and ``s_build`` (fractional coordinates at
    the build) are in internal order; ``build_cell`` is the (reduced) cell of
    the build, ``build_cell_inv`` its inverse, and ``reach`` the longest listed
    distance ``2 r_max + skin``.  ``builds`` counts the matscipy calls.
    """

    def __init__(self, user_radii, skin):
        self.user_radii = user_radii
        self.skin = float(skin)
        self.reach = 2.0 * float(user_radii.max()) + self.skin  # longest listed pair
        self.builds = 0
        self.pi = self.pj = self.shifts = None
        self.order = self.rank = np.arange(len(user_radii))
        self.radii = user_radii
        self.build_cell = self.build_cell_inv = None
        self.s_build = None
        self._s = np.empty((len(user_radii), 2))

    def update(self, positions, H):
        """Reuse the list if the bound allows it, else rebuild; return ``(s, B)``."""
        if self.pi is not None:
            B, B_inv = np.empty((2, 2)), np.empty((2, 2))
            strain = deformation_in_basis(self.build_cell, self.build_cell_inv, H, B, B_inv)
            if 0.0 <= strain and within_reuse_bound(0.0, strain, self.reach, self.skin):
                umax2 = kernels.fractional_update(positions, self.rank, B_inv, B,
                                                  self._s_build_user, self._s)
                _check_finite(umax2)
                if within_reuse_bound(umax2, strain, self.reach, self.skin):
                    return self._s, B
        return self._build(positions, H)

    def _build(self, positions, H):
        n = len(positions)
        _, Hr = reduce_lattice(H)
        s = np.empty((n, 2))
        # s_ref = 0 wraps every disc into [-1/2, 1/2) of the reduced cell
        _check_finite(kernels.fractional_update(positions, np.arange(n), np.linalg.inv(Hr), Hr,
                                                np.zeros((n, 2)), s))
        order = _spatial_order(s, Hr)
        rank = np.empty_like(order)
        rank[order] = np.arange(n)
        s0 = np.ascontiguousarray(s[order])
        radii = np.ascontiguousarray(self.user_radii[order])
        cell = np.zeros((3, 3))
        cell[:2, :2] = Hr
        cell[2, 2] = 1.0
        xyz = np.zeros((n, 3))
        xyz[:, :2] = s0 @ Hr
        i, j, S = neighbour_list("ijS", positions=xyz, cell=cell, pbc=[True, True, False],
                                 cutoff=radii + 0.5 * self.skin)
        self.pi, self.pj, self.shifts = _half_list(i, j, S)
        self.order, self.rank = order, rank
        self.radii = radii
        self.build_cell = Hr
        self.build_cell_inv = np.linalg.inv(Hr)
        self.s_build = s0
        self._s_build_user = s   # the same, in the user's order (for fractional_update)
        self._s[:] = s0
        self.builds += 1
        return self._s, Hr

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
    for p in range(i.shape[0]):
        keep[p] = i[p] < j[p] or (i[p] == j[p] and (S[p, 0] > 0 or (S[p, 0] == 0 and S[p, 1] > 0)))
    return keep


@numba.njit(cache=True)
def _half_list(i, j, S):
    """``(pi, pj, shifts)`` of the entries :func:`half_list_mask` keeps, shifts as floats."""
    keep = half_list_mask(i, j, S)
    m = np.count_nonzero(keep)
    pi = np.empty(m, dtype=i.dtype)
    pj = np.empty(m, dtype=j.dtype)
    shifts = np.empty((m, 2))
    q = 0
    for p in range(i.shape[0]):
        if keep[p]:
            pi[q] = i[p]
            pj[q] = j[p]
            shifts[q, 0] = S[p, 0]
            shifts[q, 1] = S[p, 1]
            q += 1
    return pi, pj, shifts


@numba.njit(cache=True)
def within_reuse_bound(umax2, strain, reach, skin):
    """The reuse bound: ``2 max|u| + |E|_2 (2 r_max + skin) < skin``.

    ``umax2`` is the largest squared displacement since the build, ``strain``
    the spectral norm of the cell deformation since the build, ``reach`` the
    longest listed pair distance ``2 r_max + skin``.
    """
    return 2.0 * np.sqrt(umax2) + strain * reach < skin


def _spatial_order(s, H, per_bin=4.0):
    """Disc order by bins of about ``per_bin`` discs, row by row in the reduced cell."""
    n = len(s)
    area = abs(np.linalg.det(H))
    side = np.sqrt(per_bin * area / n)
    len1 = np.linalg.norm(H[0])
    n1 = max(1, int(len1 / side))
    n2 = max(1, int(area / len1 / side))
    b1 = np.minimum((s[:, 0] + 0.5) * n1, n1 - 1).astype(np.int64)
    b2 = np.minimum((s[:, 1] + 0.5) * n2, n2 - 1).astype(np.int64)
    return np.argsort(b2 * n1 + b1, kind="stable")


def _check_finite(umax2):
    if umax2 < 0.0:
        raise ValueError("positions contain NaN or inf")

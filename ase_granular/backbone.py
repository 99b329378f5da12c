r"""The backbone: the rattler rule, the pin, the backbone matrix, rattlers relaxed apart.

Layer: core, above the pair view (:mod:`ase_granular.neighbours`), the
contact law (:mod:`ase_granular.contact`) and :mod:`ase_granular.linalg`.
Every consumer that asks which discs are rattlers (the analysis, the elastic
constants, the modes, Newton) asks :func:`find_rattlers`: a disc with fewer
than :data:`MIN_CONTACTS` contacts (``d + 1``, 3 in 2D) is a rattler, and
the removal is repeated to a fixed point.  Two contacts through distinct
images of one pair are two contacts; a contact with the disc's own image
does not hold it and does not count.

Here too: the pin of a translation-free solve (:func:`choose_pin`), the
Newton matrix of the backbone (:func:`backbone_matrix`), the typical
backbone stiffness, the rattlers' own relaxation against fixed neighbours
(:func:`relax_rattlers`) and the pairwise energy changes a line search needs
(:func:`energy_change`, :func:`flagged_energy`).  Derivations:
``docs/theory.md``, "Newton on the exact Hessian".

Why the masked pair loops here are written out rather than one loop taking
a "visit" function: numba does not cache on disk a function one of whose
arguments is another compiled function, so such a loop would be compiled
again in every process (``docs/performance.md``, "Memory and compilation").
"""
import math

import numpy as np

from .contact import energy as contact_energy
from .contact import energy_difference, force_magnitude, in_contact
from .jit import inline, jit
from .kernels import carries_overlaps, entry_geometry, pair_geometry, pair_vector
from .cell import planar_cell
from .linalg import STATUS, best_connected, cg, factorise, pin_value
from .neighbours import NeighbourList, default_skin

DIMENSION = 2
#: fewest contacts that hold a disc in place in ``d`` dimensions: ``d + 1``
MIN_CONTACTS = DIMENSION + 1


# ------------------------------------------------------------------ rattlers
def find_rattlers(i, j, n_discs, min_contacts=MIN_CONTACTS):
    """Discs not held by the network: iteratively fewer than ``min_contacts`` contacts.

    ``i, j`` list the contacts (any order, repeats are separate contacts:
    two contacts through distinct images of one pair count twice; contacts of
    a disc with its own image must be left out by the caller).  A disc with
    fewer than ``min_contacts`` (3 in 2D) contacts is a rattler; removing it
    can leave its neighbours short of contacts, so the removal is repeated
    until every remaining disc has enough (the ``min_contacts``-core of the
    contact graph, which is unique).  Returns a boolean mask.
    """
    return _prune(np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64),
                  int(n_discs), int(min_contacts))


@jit
def _prune(i, j, n, min_contacts):
    """:func:`find_rattlers`, compiled."""
    return _peel(i, j, i.shape[0], n, min_contacts)


@inline
def _peel(i, j, m, n, min_contacts):
    """The rule on the first ``m`` contacts ``i, j``: count each disc's contacts with
    discs not yet removed, remove those with too few, until none is removed."""
    rattler = np.zeros(n, np.bool_)
    count = np.empty(n, np.int64)
    while True:
        count[:] = 0
        for c in range(m):
            if not (rattler[i[c]] or rattler[j[c]]):
                count[i[c]] += 1
                count[j[c]] += 1
        removed = False
        for q in range(n):
            if not rattler[q] and count[q] < min_contacts:
                rattler[q] = True
                removed = True
        if not removed:
            return rattler


@jit
def _pair_rattlers(pairs, min_contacts):
    """The rule on the list's contacts (a disc's contact with its own image left out);
    the mask in the user's order."""
    m = pairs.i_p.shape[0]
    n = pairs.order_n.shape[0]
    i_c = np.empty(m, np.int64)
    j_c = np.empty(m, np.int64)
    k = 0
    overlap_p, given = pairs.overlap_p, carries_overlaps(pairs)
    for p in range(m):
        i, j, dx, dy = pair_vector(pairs, p)
        if i == j:
            continue
        if in_contact(entry_geometry(overlap_p, given, p, dx, dy,
                                     pairs.radius_n[i] + pairs.radius_n[j])[1]):
            i_c[k] = i
            j_c[k] = j
            k += 1
    rattler_n = _peel(i_c, j_c, k, n, min_contacts)
    out = np.empty(n, np.bool_)
    for q in range(n):
        out[pairs.order_n[q]] = rattler_n[q]
    return out


def rattlers(pairs):
    """The rattler mask (the user's order) of the contacts of a pair view (:func:`find_rattlers`)."""
    return _pair_rattlers(pairs, MIN_CONTACTS)


# ------------------------------------------------------------------ the pin and the matrix
def choose_pin(H, rattler, previous=-1):
    """The disc to pin in a translation-free solve of the backbone of ``H``.

    ``previous`` while it is in the backbone (a kept factor stays valid);
    else the best-connected backbone disc (:func:`ase_granular.linalg.best_connected`);
    -1 if every disc is a rattler.
    """
    if previous >= 0 and not rattler[previous]:
        return previous
    return best_connected(H, rattler)


@jit
def backbone_matrix(indptr, indices, data, rattler, floor, pin, pin_value):
    """The Newton matrix ``A`` from the Hessian's CSR arrays, in place (``docs/theory.md``, "One iteration").

    Blocks of contacts with a rattler on either side are zeroed (diagonal
    blocks adjusted: what is left is the Hessian of the backbone's own
    contacts), each rattler's diagonal gets ``floor``, and disc ``pin``
    (-1: none) gets ``pin_value``.  Rows ``2q, 2q + 1`` hold the blocks of
    disc ``q`` in the same columns, as
    :func:`ase_granular.hessian.hessian_csr` writes them.
    """
    n = rattler.shape[0]
    for q in range(n):
        r0 = indptr[2 * q]
        r1 = indptr[2 * q + 1]
        diag = -1
        axx = axy = ayy = 0.0
        for w in range(0, r1 - r0, 2):
            c = indices[r0 + w] >> 1
            if c == q:
                diag = w
                continue
            if not (rattler[q] or rattler[c]):
                continue
            axx += data[r0 + w]          # the block is -K: adding it removes +K
            axy += data[r0 + w + 1]
            ayy += data[r1 + w + 1]
            data[r0 + w] = 0.0
            data[r0 + w + 1] = 0.0
            data[r1 + w] = 0.0
            data[r1 + w + 1] = 0.0
        if diag < 0:
            continue
        d0 = r0 + diag
        d1 = r1 + diag
        if rattler[q]:
            data[d0] = floor
            data[d0 + 1] = 0.0
            data[d1] = 0.0
            data[d1 + 1] = floor
            continue
        data[d0] += axx
        data[d0 + 1] += axy
        data[d1] += axy
        data[d1 + 1] += ayy
        if q == pin:
            data[d0] += pin_value
            data[d1 + 1] += pin_value



def backbone_system(H, rattler, previous_pin=-1):
    """Make ``H`` (the Hessian, CSR, rows in the user's order) the backbone's Newton matrix,
    in place: rattlers decoupled (:func:`backbone_matrix`), a disc pinned
    (:func:`choose_pin`, :func:`ase_granular.linalg.pin_value`).

    Returns ``(pin, typical)``, the pinned disc (-1: no backbone, ``H``
    unchanged) and the typical backbone stiffness.
    """
    pin = choose_pin(H, rattler, previous_pin)
    if pin < 0:
        return pin, 0.0
    diagonal = H.diagonal()
    typical = typical_stiffness(diagonal, rattler)
    backbone_matrix(H.indptr, H.indices, H.data, rattler, typical, pin, pin_value(diagonal, pin))
    return pin, typical


def typical_stiffness(diagonal, rattler):
    """A typical backbone stiffness: the median diagonal entry of the backbone's rows.

    The rattlers' decoupled rows get it: their value does not change the
    solution (their right-hand side is zero), and a disc that joins or
    leaves the rattlers then leaves the stale preconditioner's eigenvalues
    near 1 instead of adding an outlier.
    """
    rows = diagonal.reshape(-1, 2)[~rattler]
    return float(np.median(rows)) if rows.size and np.median(rows) > 0 else 1.0



@jit
def energy_change(D, i_p, j_p, radius_n, keep_n, u_n, t, k, alpha):
    """``E(x + t u) - E(x)`` over the contacts between ``keep_n`` discs, summed pair by pair.

    ``D`` the pair vectors at ``x`` (:meth:`~ase_granular.neighbours.PairView.branch_vectors`), ``i_p, j_p`` the
    entries' discs and ``radius_n`` their radii, ``u_n`` the step (internal
    order).  Accurate to the rounding of the change, not of the energy
    (``docs/theory.md``, "The energy change, pair by pair"); compensated (Neumaier) summation.
    """
    total = 0.0
    comp = 0.0
    for p in range(D.shape[0]):
        i = i_p[p]
        j = j_p[p]
        if i == j or not (keep_n[i] and keep_n[j]):
            continue
        ex = t * (u_n[j, 0] - u_n[i, 0])
        ey = t * (u_n[j, 1] - u_n[i, 1])
        dx = D[p, 0]
        dy = D[p, 1]
        sigma = radius_n[i] + radius_n[j]
        d0, delta0 = pair_geometry(dx, dy, sigma)
        d1, delta1 = pair_geometry(dx + ex, dy + ey, sigma)
        if not (in_contact(delta0) or in_contact(delta1)):
            continue
        # delta1 - delta0 = d0 - d1 = -(2 D.e + e.e) / (d0 + d1), without cancellation
        change = -(2.0 * (dx * ex + dy * ey) + ex * ex + ey * ey) / (d0 + d1)
        term = energy_difference(delta0, delta1, change, k, alpha)
        s = total + term
        if abs(total) >= abs(term):
            comp += (total - s) + term
        else:
            comp += (term - s) + total
        total = s
    return total + comp


@jit
def flagged_energy(pairs, flag_n):
    """Energy of the contacts with a flagged disc (``flag_n``, internal order) on either side."""
    radii, k, alpha = pairs.radius_n, pairs.k, pairs.alpha
    total = 0.0
    overlap_p, given = pairs.overlap_p, carries_overlaps(pairs)
    for p in range(pairs.i_p.shape[0]):
        i, j, dx, dy = pair_vector(pairs, p)
        if i == j or not (flag_n[i] or flag_n[j]):
            continue
        d, delta = entry_geometry(overlap_p, given, p, dx, dy, radii[i] + radii[j])
        total += contact_energy(delta, k, alpha)
    return total


@inline
def _rattler_terms(pairs, x, adjacency, start, r, px, py):
    """Energy of disc ``r`` at ``(px, py)`` against its neighbours at ``x``, its force,
    and the Gauss-Newton matrix ``sum (f / delta) n n^T`` of its overlaps."""
    radii, k, alpha = pairs.radius_n, pairs.k, pairs.alpha
    energy = fx = fy = gxx = gxy = gyy = 0.0
    for w in range(start[r], start[r + 1]):
        p = adjacency[w]
        i = pairs.i_p[p]
        j = pairs.j_p[p]
        o = pairs.image_p[p]
        if i == r:       # vector from the neighbour's (j's) image to r
            vx = px - x[j, 0] - pairs.offset_sc[o, 0]
            vy = py - x[j, 1] - pairs.offset_sc[o, 1]
        else:
            vx = px - x[i, 0] + pairs.offset_sc[o, 0]
            vy = py - x[i, 1] + pairs.offset_sc[o, 1]
        d, delta = pair_geometry(vx, vy, radii[i] + radii[j])
        if not (in_contact(delta) and d > 0.0):
            continue
        f = force_magnitude(delta, k, alpha)
        energy += contact_energy(delta, k, alpha)
        nx = vx / d
        ny = vy / d
        fx += f * nx
        fy += f * ny
        s = f / delta
        gxx += s * nx * nx
        gxy += s * nx * ny
        gyy += s * ny * ny
    return energy, fx, fy, gxx, gxy, gyy


@jit
def relax_rattlers(pairs, rattler_n, cap, shift, overshoot, sweeps, ftol):
    """Move each rattler off its overlaps, its neighbours held
    (``docs/theory.md``, "The rattlers' relaxation: Gauss-Newton on the overlaps").

    Gauss-Seidel sweeps (at most ``sweeps``) over the rattlers (internal
    order, mask ``rattler_n``) while one of them has a force above ``ftol``;
    each rattler's whole move stays within ``cap`` (a quarter of the pairs'
    skin, :class:`RattlerPairs`: two rattlers then approach by at most half of
    it, and the pairs given still hold all their contacts).  Returns the displacements (N x 2, internal order; zero for the rest) and
    the largest rattler force left.
    """
    n = pairs.x_nc.shape[0]
    m = pairs.i_p.shape[0]
    start = np.zeros(n + 1, np.int64)
    for p in range(m):
        i = pairs.i_p[p]
        j = pairs.j_p[p]
        if i != j and (rattler_n[i] or rattler_n[j]):
            if rattler_n[i]:
                start[i + 1] += 1
            if rattler_n[j]:
                start[j + 1] += 1
    for q in range(n):
        start[q + 1] += start[q]
    fill = start[:-1].copy()
    adjacency = np.empty(start[n], np.int64)
    for p in range(m):
        i = pairs.i_p[p]
        j = pairs.j_p[p]
        if i != j and (rattler_n[i] or rattler_n[j]):
            if rattler_n[i]:
                adjacency[fill[i]] = p
                fill[i] += 1
            if rattler_n[j]:
                adjacency[fill[j]] = p
                fill[j] += 1
    x = pairs.x_nc.copy()
    u = np.zeros((n, 2))
    worst = 0.0
    for sweep in range(sweeps):
        worst = 0.0
        for r in range(n):
            if not rattler_n[r]:
                continue
            e0, fx, fy, gxx, gxy, gyy = _rattler_terms(pairs, x, adjacency, start, r,
                                                       x[r, 0], x[r, 1])
            force = math.sqrt(fx * fx + fy * fy)
            worst = max(worst, force)
            if force <= ftol:
                continue
            mu = shift * (gxx + gyy)
            axx = gxx + mu
            ayy = gyy + mu
            det = axx * ayy - gxy * gxy
            if not det > 0.0:
                continue
            sx = (1.0 + overshoot) * (ayy * fx - gxy * fy) / det
            sy = (1.0 + overshoot) * (axx * fy - gxy * fx) / det
            length = math.sqrt(sx * sx + sy * sy)
            room = cap - math.sqrt(u[r, 0] * u[r, 0] + u[r, 1] * u[r, 1])
            if not room > 0.0:
                continue
            if length > room:          # every rattler stays within cap of its start,
                sx *= room / length    # where the pairs given hold all its contacts
                sy *= room / length
            for _ in range(30):        # halve until the rattler's own energy decreases
                e1 = _rattler_terms(pairs, x, adjacency, start, r, x[r, 0] + sx,
                                    x[r, 1] + sy)[0]
                if e1 < e0:
                    x[r, 0] += sx
                    x[r, 1] += sy
                    u[r, 0] += sx
                    u[r, 1] += sy
                    break
                sx *= 0.5
                sy *= 0.5
        if worst <= ftol:
            break
    return u, worst


class RattlerPairs:
    """The pairs a rattlers' relaxation moves on, with their cap (a quarter of their skin).

    ``pairs, cap = rattler_pairs(atoms)``: the calculator's pair view if its
    list's skin is at least the default (:func:`~ase_granular.neighbours.default_skin`),
    else the view of a list of this object's own with the default skin (kept,
    and reused while provably complete, as the calculator's), with the
    calculator's ``k`` and ``alpha``.  A rattler's move in
    :func:`relax_rattlers` is capped at a quarter of that skin, so the pairs
    hold all the contacts its move can make, and the cap is a length of the
    packing (a tenth of the mean radius), not of the calculator's skin, which
    may be tiny or zero.
    """

    def __init__(self):
        self._list = None

    def __call__(self, atoms):
        calc = atoms.calc
        pairs = calc.pair_view(atoms)
        radii = calc.neighbour_list.user_radii
        skin = default_skin(radii)
        if calc.neighbour_list.skin >= skin:
            return pairs, 0.25 * calc.neighbour_list.skin
        nl = self._list
        if nl is None or not np.array_equal(nl.user_radii, radii):
            nl = self._list = NeighbourList(radii, skin)
        H, _ = planar_cell(atoms.cell.array, atoms.pbc)
        view = nl.update(atoms.arrays["positions"], H, np.empty((len(atoms), 3)))
        return view._replace(k=pairs.k, alpha=pairs.alpha), 0.25 * skin


# ------------------------------------------------------------------ the kept factor
class KeptFactor:
    """A factorised, positive definite Newton matrix (:class:`~ase_granular.linalg.Factor`),
    its pin, its relative shift (0: the exact matrix), and whether it is current (of this
    iterate's matrix)."""

    __slots__ = ("ldl", "pin", "shift", "current", "arrays")

    def __init__(self, ldl, pin, shift):
        self.ldl = ldl
        self.pin = pin
        self.shift = shift
        self.current = True
        self.arrays = ldl.arrays

    def solve(self, b):
        return self.ldl.solve(b)


class BackboneSolver:
    """Solves with backbone Newton matrices, one factorisation kept from matrix to matrix.

    A fresh factor solves its own matrix; a stale one (the positions have
    moved) preconditions CG on the next matrices (inexact Newton), until CG
    needs a fresh one.  Where a matrix is indefinite, :meth:`factorise`
    shifts it (Levenberg-Marquardt, :attr:`shift`) until the factor's inertia
    says positive definite.  The fill-reducing order of the first
    factorisation is kept while the fill grows by less than a quarter.
    Derivation and policy: ``docs/theory.md``, "Newton on the exact Hessian".

    Counts its work in ``n_factorisations``, ``n_solves`` (one per CG
    iteration, or per direct solve) and ``n_cg_iterations``.
    """

    def __init__(self, min_shift, max_shift, max_shifted_steps):
        self.min_shift = min_shift
        self.max_shift = max_shift
        self.max_shifted_steps = max_shifted_steps
        self.factor = None          # the KeptFactor, or None
        self.shift = 0.0            # the relative shift of the next factorisation
        self._ordering = None
        self._fill = 0
        self.n_factorisations = 0
        self.n_solves = 0
        self.n_cg_iterations = 0

    def system(self, H, rattler):
        """:func:`backbone_system` of ``H``; the factor's pin is kept while it is in the
        backbone (:func:`choose_pin`)."""
        return backbone_system(H, rattler, self.factor.pin if self.factor is not None else -1)

    def stale(self):
        """The positions moved: the factor, if any, is kept only as a preconditioner."""
        if self.factor is not None:
            self.factor.current = False

    def needs_factor(self, pin):
        """Whether :meth:`factorise` must run before a solve with pin ``pin``."""
        return self.factor is None or self.factor.pin != pin or self.factor.shift > 0.0

    def factorise(self, A, pin, typical):
        """Factorise ``A``, or ``A + s m I`` if ``A`` is not positive definite.

        ``m`` is the typical backbone stiffness and ``s`` the relative shift
        (Levenberg and Marquardt's): while ``A`` is indefinite, the first of
        ``s_0, 10 s_0, ...`` up to ``max_shift`` that makes it positive
        definite, found by the factor's inertia (``s_0``: the last shift, or
        on entering a tenth of the most negative pivot of ``A``'s factor
        relative to ``m``, at least ``min_shift``).  Returns False if no shift
        up to ``max_shift`` is enough (or shifts are not allowed).
        """
        if self.shift == 0.0:
            ldl = self._ldl(A)
            if ldl.positive_definite:
                self.factor = KeptFactor(ldl, pin, 0.0)
                return True
            self.stale()                       # the last positive definite one stays,
            if self.max_shifted_steps == 0:    # as a preconditioner for later steps
                return False
            # a first guess from the most negative pivot (a tenth of it, relative)
            pivot = float(np.min(ldl.arrays[3], initial=0.0))
            self.shift = min(max(self.min_shift, -0.1 * pivot / typical), self.max_shift)
        diagonal = A.diagonal()
        shifted = A.copy()
        while self.shift <= self.max_shift:
            shifted.setdiag(diagonal + self.shift * typical)
            ldl = self._ldl(shifted)
            if ldl.positive_definite:
                self.factor = KeptFactor(ldl, pin, self.shift)
                return True
            self.shift *= 10.0
        self.shift = 0.0
        self.stale()
        return False

    def accepted(self):
        """A step with the factor was taken: the shift is lowered by 0.3 (below
        ``min_shift``: the exact matrix next), and the factor is stale."""
        self.stale()
        self.shift = 0.3 * self.shift if self.shift > self.min_shift else 0.0

    def _ldl(self, A):
        """:func:`~ase_granular.linalg.factorise` ``A`` in the kept order (counted)."""
        self.n_factorisations += 1
        order = self._ordering
        if order is not None and len(order) != A.shape[0]:
            order = None
        ldl = factorise(A, order)
        if order is None:
            self._ordering = ldl.q
            self._fill = ldl.nnz
        elif ldl.nnz > 1.25 * self._fill:
            self._ordering = None                # the next factorisation orders afresh
        return ldl

    def solve(self, b):
        """The factor's own solution of its (shifted) matrix, counted."""
        self.n_solves += 1
        return self.factor.solve(b)

    def cg(self, A, b, tol, maxiter, row_tol=0.0):
        """Truncated CG on ``A x = b`` preconditioned with the factor
        (:func:`ase_granular.linalg.cg`, compiled); counts the iterations and the solves.
        Returns ``(x, iterations, status)``, status a name of
        :data:`ase_granular.linalg.STATUS`."""
        x, code, iterations = cg(A, b, rtol=0.0, atol=float(tol), maxiter=int(maxiter),
                                 M=self.factor.ldl, row_atol=float(row_tol))
        self.n_cg_iterations += int(iterations)
        self.n_solves += int(iterations)
        return x, int(iterations), STATUS[code]

    def solve_rhs(self, H, rattler, rhs, rtol, maxiter):
        """Solve ``A u = rhs`` with the backbone Newton matrix made of ``H`` (in place).

        ``rhs`` (N x 2, the user's order; rattler rows ignored) should be
        orthogonal to the translations.  The factor preconditions CG (it is
        refreshed if CG stalls, or made if there is none; a shifted factor of
        an indefinite matrix gives its own, damped, solution).  Returns ``u``
        (N x 2, zero on the rattlers), or None if the backbone Hessian is not
        positive definite.
        """
        n = len(rattler)
        pin, typical = self.system(H, rattler)
        if pin < 0:
            return np.zeros((n, 2))
        b = np.array(rhs, dtype=float).reshape(n, 2)
        b[rattler] = 0.0
        b = b.ravel()
        tol = rtol * float(np.sqrt(b @ b))
        for attempt in range(2):
            if attempt == 1 or self.needs_factor(pin):
                self.shift = 0.0
                if not self.factorise(H, pin, typical):
                    return None
                if self.factor.shift > 0.0:    # indefinite: the shifted (damped) response
                    return self.solve(b).reshape(n, 2)
            u, _, status = self.cg(H, b, tol, maxiter)
            if status == "converged":
                return u.reshape(n, 2)
            if status == "curvature" and self.factor.current:
                return None
        return None

r"""A preconditioner for ASE's own optimisers, from the contact network.

Layer: minimisers, on the calculator's public seam
(:func:`ase_granular.analysis.contact_network`, i.e.
:meth:`~ase_granular.GranularCalculator.pair_view`) and the contact law
(:mod:`ase_granular.contact`).  :class:`ContactPrecon` is an
:class:`ase.optimize.precon.Precon` for ``PreconLBFGS`` and ``PreconFIRE``::

    from ase.optimize.precon import PreconLBFGS
    from ase_granular.optimize import ContactPrecon

    atoms.calc = GranularCalculator()
    PreconLBFGS(atoms, precon=ContactPrecon(), logfile=None).run(fmax=1e-8)

The matrix: in the plane ``P = L + mu0 s I``, ``L`` the Laplacian of the
contact network with the 2x2 blocks ``K_c = w_c n n^T`` (``block='normal'``,
the exact Hessian without its tangential term, so positive semi-definite and
at least as stiff) or ``w_c I`` (``block='isotropic'``), ``w_c = phi''`` of
each contact (capped at ``stiffness_cap`` times the median for
``alpha < 2``), ``s`` the median ``w_c`` and ``mu0`` a relative shift; z rows
and ``FixAtoms`` discs get ``s I``, decoupled.  Rows are ASE's
(``x0, y0, z0, x1, ...``), units the Hessian's.  ``P`` is factorised by
:func:`ase_granular.linalg.factorise` and rebuilt only (1) when never
built, on ``reinitialize=True`` or a change of N, ``k``, ``alpha`` or the
fixed discs, (2) when more than ``rebuild_fraction`` of the contacts of the
last build were made or broken (``0``: any change), or (3) after
``max_age`` calls (``None``: never for age); between builds ``P`` and its
factors stay exactly the same.  ``n_builds``, ``n_calls`` and ``n_solves``
count.

Derivation, and why ASE's energy-based line searches stall near the force
floor whatever the preconditioner: ``docs/theory.md``, section "The contact
preconditioner"; the choice of the defaults: ``docs/performance.md``, "The
contact preconditioner: its shift and its rebuilds".
"""
import numpy as np
import scipy.sparse
from ase import Atoms
from ase.constraints import FixAtoms
from ase.filters import Filter
from ase.optimize.precon import Precon

from ..analysis import contact_network, disc_radii
from ..calculator import granular_calculator
from ..contact import stiffness_array
from ..kernels import contact_mask
from ..linalg import factorise

BLOCKS = ("normal", "isotropic")


def _factorise(A, block):
    """The factor of ``P_xy``: rows in 2 x 2 disc blocks (``"normal"``) or one a disc."""
    return factorise(A, block=2 if block == "normal" else 1)


def _check_atoms(atoms):
    """The Atoms and its GranularCalculator, or a TypeError naming the fix."""
    if isinstance(atoms, Filter):
        raise TypeError("ContactPrecon preconditions the disc positions at fixed cell; "
                        "filters (variable_cell=True, UnitCellFilter, ...) are not "
                        "supported: relax the cell with "
                        "ase_granular.optimize.FIRE(atoms, pressure=p)")
    if not isinstance(atoms, Atoms):
        raise TypeError(f"ContactPrecon needs an ase.Atoms, got {type(atoms).__name__}")
    return granular_calculator(atoms, "ContactPrecon")


def fixed_discs(atoms):
    """Boolean mask of the discs held by ``FixAtoms``; TypeError for other constraints."""
    fixed = np.zeros(len(atoms), dtype=bool)
    for constraint in atoms.constraints:
        if not isinstance(constraint, FixAtoms):
            raise TypeError("ContactPrecon supports only FixAtoms constraints, got "
                            f"{type(constraint).__name__}")
        fixed[constraint.index] = True
    return fixed


def contact_weights(overlap, k, alpha, stiffness_cap=None):
    """``w_c = phi''`` of each contact (:func:`~ase_granular.contact.stiffness_array`).

    For ``alpha < 2`` (``phi''`` unbounded as a contact opens) the weights are
    capped at ``stiffness_cap`` times their median; otherwise ``stiffness_cap``
    is ignored.
    """
    w = stiffness_array(overlap, k, alpha)
    if alpha < 2.0 and stiffness_cap is not None and len(w):
        w = np.minimum(w, stiffness_cap * np.median(w))
    return w


def reference_stiffness(weights, atoms, k, alpha):
    """``s``: the median contact weight, or ``phi''`` at 1 % of the mean diameter if none."""
    if len(weights):
        s = float(np.median(weights))
        if s > 0.0:
            return s
    overlap = 0.02 * float(disc_radii(atoms).mean())
    return float(stiffness_array(overlap, k, alpha))


def contact_laplacian(n, i, j, branch, weights, block="normal", fixed=None):
    """The 2N x 2N Laplacian ``L`` of the module docstring (CSR, rows ``x0, y0, x1, ...``).

    ``i, j`` the discs of each contact, ``branch`` (M x 2) its branch vector,
    ``weights`` its ``w_c``.  Contacts with ``i == j`` add nothing; a contact
    of two coincident discs (no direction) adds ``w_c I / 2``, its block
    averaged over the directions.  With a
    ``fixed`` mask, the rows and columns of fixed discs are left empty and a
    contact of a free disc with a fixed one adds only to the free disc's
    diagonal block.
    """
    if block not in BLOCKS:
        raise ValueError(f"block must be one of {BLOCKS}, got {block!r}")
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    branch = np.asarray(branch, dtype=float).reshape(-1, 2)
    weights = np.asarray(weights, dtype=float)
    other = i != j
    i, j, branch, weights = i[other], j[other], branch[other], weights[other]
    if block == "normal":
        d2 = np.einsum("pc,pc->p", branch, branch)
        coincident = d2 == 0.0        # no direction: the block averaged over them, w I / 2
        scale = np.divide(weights, d2, out=np.zeros_like(weights), where=~coincident)
        kxx = np.where(coincident, 0.5 * weights, scale * branch[:, 0] ** 2)
        kxy = scale * branch[:, 0] * branch[:, 1]
        kyy = np.where(coincident, 0.5 * weights, scale * branch[:, 1] ** 2)
    else:
        kxx, kxy, kyy = weights, np.zeros_like(weights), weights
    free_i = np.ones(len(i), dtype=bool) if fixed is None else ~fixed[i]
    free_j = np.ones(len(j), dtype=bool) if fixed is None else ~fixed[j]
    both = free_i & free_j
    rows, cols, vals = [], [], []

    def add(a, b, sign, mask):
        a, b = a[mask], b[mask]
        for (r, c), v in (((0, 0), kxx), ((0, 1), kxy), ((1, 0), kxy), ((1, 1), kyy)):
            rows.append(2 * a + r)
            cols.append(2 * b + c)
            vals.append(sign * v[mask])

    add(i, i, 1.0, free_i)
    add(j, j, 1.0, free_j)
    add(i, j, -1.0, both)
    add(j, i, -1.0, both)
    out = scipy.sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                          np.concatenate(cols))),
                                  shape=(2 * n, 2 * n)).tocsr()
    out.sum_duplicates()
    return out


def scalar_laplacian(n, i, j, weights, fixed=None):
    """The N x N weighted graph Laplacian ``sum_c w_c (e_i - e_j)(e_i - e_j)^T`` (CSR).

    ``block='isotropic'`` is this matrix times ``I_2`` (each coordinate
    apart); contacts with ``i == j`` and the ``fixed`` discs are treated as
    in :func:`contact_laplacian`.
    """
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    weights = np.asarray(weights, dtype=float)
    other = i != j
    i, j, weights = i[other], j[other], weights[other]
    free_i = np.ones(len(i), dtype=bool) if fixed is None else ~fixed[i]
    free_j = np.ones(len(j), dtype=bool) if fixed is None else ~fixed[j]
    both = free_i & free_j
    rows = np.concatenate([i[free_i], j[free_j], i[both], j[both]])
    cols = np.concatenate([i[free_i], j[free_j], j[both], i[both]])
    vals = np.concatenate([weights[free_i], weights[free_j], -weights[both], -weights[both]])
    out = scipy.sparse.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
    out.sum_duplicates()
    return out


def contact_keys(pairs):
    """The contacting pairs of a :class:`~ase_granular.neighbours.PairView`, sorted.

    Each contact as the integer ``min(i, j) * N + max(i, j)`` (user indices),
    the pairs of :func:`~ase_granular.analysis.contact_network` without its
    geometry: what the rebuild policy compares.
    """
    touching = contact_mask(pairs)
    i = pairs.order_n[pairs.i_p[touching]].astype(np.int64)
    j = pairs.order_n[pairs.j_p[touching]].astype(np.int64)
    return np.sort(np.minimum(i, j) * len(pairs.order_n) + np.maximum(i, j))


def changed_contacts(a, b):
    """How many contacts are in one of the sorted key arrays ``a``, ``b`` and not the other."""
    if len(a) == 0 or len(b) == 0:
        return len(a) + len(b)
    at = np.minimum(np.searchsorted(b, a), len(b) - 1)
    common = int(np.count_nonzero(b[at] == a))
    return len(a) + len(b) - 2 * common


def _positive_int_or_none(name, value):
    if value is not None and (not isinstance(value, (int, np.integer)) or isinstance(value, bool)
                              or value < 1):
        raise ValueError(f"{name} must be a positive integer or None, got {value!r}")


class ContactPrecon(Precon):
    """The contact-stiffness Laplacian of a disc packing as an ASE preconditioner.

    ``P = L + mu0 s I`` in the plane and ``s I`` for z (module docstring),
    factorised once per build and rebuilt by the policy of the module
    docstring.  Use with ``PreconLBFGS(atoms, precon=ContactPrecon())`` or
    ``PreconFIRE(atoms, precon=ContactPrecon())``, with or without
    ``use_armijo``.  Needs ``atoms.calc`` to be a
    :class:`~ase_granular.GranularCalculator` (else ``TypeError``), at fixed
    cell (no filters); ``FixAtoms`` is supported.

    Parameters
    ----------
    mu0 : float
        Diagonal shift relative to the reference stiffness ``s`` (> 0).
    block : {'normal', 'isotropic'}
        Each contact's block: ``w n n^T`` (a 2N x 2N factorisation) or
        ``w I`` (an N x N one, applied to x and y apart: cheaper to build and
        apply, weaker).
    rebuild_fraction : float
        Rebuild when more than this fraction of the contacts of the last
        build have been made or broken (0: at any change; in [0, 1)).
    max_age : int or None
        Rebuild after this many calls even if the contacts are the same
        (None: only when they change).
    stiffness_cap : float
        For ``alpha < 2``: contact stiffnesses capped at this multiple of
        their median.

    Attributes
    ----------
    n_builds, n_calls, n_solves : int
        Factorisations, calls of :meth:`make_precon`, solves.
    s : float
        The reference stiffness of the current build.
    """

    def __init__(self, mu0=0.1, block="normal", rebuild_fraction=0.05, max_age=20,
                 stiffness_cap=100.0):
        if not (np.isfinite(mu0) and mu0 > 0.0):
            raise ValueError(f"mu0 must be positive and finite, got {mu0!r}")
        if block not in BLOCKS:
            raise ValueError(f"block must be one of {BLOCKS}, got {block!r}")
        if not (np.isfinite(rebuild_fraction) and 0.0 <= rebuild_fraction < 1.0):
            raise ValueError(f"rebuild_fraction must be in [0, 1), got {rebuild_fraction!r}")
        _positive_int_or_none("max_age", max_age)
        if not (np.isfinite(stiffness_cap) and stiffness_cap >= 1.0):
            raise ValueError(f"stiffness_cap must be at least 1, got {stiffness_cap!r}")
        self.mu0 = float(mu0)
        self.block = block
        self.rebuild_fraction = float(rebuild_fraction)
        self.max_age = max_age
        self.stiffness_cap = float(stiffness_cap)
        self.n_builds = self.n_calls = self.n_solves = 0
        self.s = None
        self._factor = self._A = self._P = None
        self._key = self._pairs = None
        self._n = 0
        self._age = 0

    # ---------------------------------------------------------------- building
    def make_precon(self, atoms, reinitialize=None):
        """Bring ``P`` up to date for ``atoms``, rebuilding only as the module docstring says.

        ``reinitialize=True`` forces a rebuild.  Raises ``TypeError`` unless
        ``atoms`` is an Atoms with a GranularCalculator and at most
        ``FixAtoms`` constraints.
        """
        calc = _check_atoms(atoms)
        fixed = fixed_discs(atoms)
        self.n_calls += 1
        self._age += 1
        n = len(atoms)
        k, alpha = float(calc.parameters["k"]), float(calc.parameters["alpha"])
        key = (n, k, alpha, fixed.tobytes())
        pairs = contact_keys(calc.pair_view(atoms))
        if (self._factor is not None and not reinitialize and key == self._key
                and (self.max_age is None or self._age < self.max_age)):
            if np.array_equal(pairs, self._pairs):
                return
            if self.rebuild_fraction > 0.0 and changed_contacts(pairs, self._pairs) <= \
                    self.rebuild_fraction * len(self._pairs):
                return
        self._build(atoms, contact_network(atoms), fixed, k, alpha)
        self._key, self._pairs, self._age = key, pairs, 0

    def _build(self, atoms, network, fixed, k, alpha):
        n = len(atoms)
        weights = contact_weights(network.overlap, k, alpha, self.stiffness_cap)
        s = reference_stiffness(weights, atoms, k, alpha)
        held = fixed if fixed.any() else None
        if self.block == "normal":
            L = contact_laplacian(n, network.i, network.j, network.branch, weights, "normal",
                                  held)
            fixed_rows = np.repeat(fixed, 2)
        else:
            L = scalar_laplacian(n, network.i, network.j, weights, held)
            fixed_rows = fixed
        diagonal = np.where(fixed_rows, s, self.mu0 * s)
        A = (L + scipy.sparse.diags(diagonal, format="csr")).tocsr()
        A = (0.5 * (A + A.T)).tocsr()     # exactly symmetric (sums of duplicates in any order)
        A.sort_indices()
        self._factor = _factorise(A, self.block)
        self._A, self.s, self._P, self._n = A, s, None, n
        self.n_builds += 1

    def _require(self):
        if self._factor is None:
            raise RuntimeError("ContactPrecon: call make_precon(atoms) first")

    def _vector(self, x):
        self._require()
        x = np.asarray(x, dtype=float)
        if x.size != 3 * self._n:
            raise ValueError(f"expected a vector of 3 N = {3 * self._n} entries, got {x.size}")
        return x.reshape(self._n, 3)

    # ---------------------------------------------------------------- applying
    def solve(self, x):
        """``P^-1 x`` for a 3N vector (ASE's row order); returns a flat array."""
        x = self._vector(x)
        y = np.empty_like(x)
        xy = np.ascontiguousarray(x[:, :2])
        if self.block == "normal":
            y[:, :2] = self._factor.solve(xy.reshape(-1)).reshape(-1, 2)
        else:
            y[:, :2] = self._factor.solve(xy)
        y[:, 2] = x[:, 2] / self.s
        self.n_solves += 1
        return y.reshape(-1)

    def Pdot(self, x):
        """``P x`` for a 3N vector; returns a flat array."""
        x = self._vector(x)
        y = np.empty_like(x)
        xy = np.ascontiguousarray(x[:, :2])
        if self.block == "normal":
            y[:, :2] = (self._A @ xy.reshape(-1)).reshape(-1, 2)
        else:
            y[:, :2] = self._A @ xy
        y[:, 2] = self.s * x[:, 2]
        return y.reshape(-1)

    @property
    def P(self):
        """The whole 3N x 3N matrix (CSR), ASE's row order ``x0, y0, z0, x1, ...``."""
        self._require()
        if self._P is None:
            n = self._n
            A = self._A if self.block == "normal" else \
                scipy.sparse.kron(self._A, scipy.sparse.identity(2))
            coo = A.tocoo()
            z = 3 * np.arange(n) + 2
            rows = np.concatenate([3 * (coo.row // 2) + coo.row % 2, z])
            cols = np.concatenate([3 * (coo.col // 2) + coo.col % 2, z])
            vals = np.concatenate([coo.data, np.full(n, self.s)])
            self._P = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(3 * n, 3 * n))
        return self._P

    def asarray(self):
        """``P`` as a dense 3N x 3N array."""
        return self.P.toarray()

    def __getstate__(self):
        # the matrix is pickled, and factorised again on loading
        state = self.__dict__.copy()
        state["_factor"] = state["_P"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        if self._A is not None:
            self._factor = _factorise(self._A, self.block)

    def copy(self):
        """A new, unbuilt ContactPrecon with the same parameters (``copy.deepcopy`` keeps the
        current matrix, factorised afresh)."""
        return ContactPrecon(mu0=self.mu0, block=self.block,
                             rebuild_fraction=self.rebuild_fraction, max_age=self.max_age,
                             stiffness_cap=self.stiffness_cap)

    def __repr__(self):
        return (f"ContactPrecon(mu0={self.mu0!r}, block={self.block!r}, "
                f"rebuild_fraction={self.rebuild_fraction!r}, max_age={self.max_age!r}, "
                f"stiffness_cap={self.stiffness_cap!r})")

"""Vibrational modes and the density of states of a packing, from its exact Hessian.

Layer: analysis.  With unit masses the eigenvalues of the Hessian
(:func:`ase_granular.hessian.hessian_matrix`) are the squared angular
frequencies ``omega**2``; with masses ``m_i`` those of the dynamical matrix
``M^-1/2 H M^-1/2``.  Rattlers add zero modes and are removed by default,
and the two rigid translations of a periodic packing are exact zero modes,
dropped by default.

The lowest modes of a large packing
-----------------------------------
``vibrational_modes(atoms, n_modes=k)`` returns the ``k`` lowest eigenvalues,
negative ones included (an unstable packing, a saddle of the energy).  ARPACK's
shift-invert mode returns the eigenvalues *nearest* its shift ``sigma``, which
are the lowest only if no eigenvalue lies below ``sigma``.  That is checked,
not assumed: ``H - sigma I`` is factorised by SuperLU with a symmetric
ordering and diagonal pivots, ``P (H - sigma I) P^T = L D L^T`` in effect, and
by Sylvester's law of inertia the number of negative pivots (the diagonal of
``U = D L^T``) is the number of eigenvalues below ``sigma``
(:func:`negative_pivots`).  With none, the same factorisation serves the
shift-invert iterations.  Otherwise the lowest eigenvalue is estimated (a
Lanczos run for the smallest algebraic eigenvalue), the shift is put below it
and the count checked again, moving down to the Gershgorin bound (below every
eigenvalue) if needed; see :func:`shift_below_spectrum`.
"""
import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from .analysis import rattler_mask
from .hessian import hessian_matrix

#: most discs :func:`vibrational_modes` diagonalises densely (``n_modes=None``)
DENSE_LIMIT = 2048


# ------------------------------------------------------------------ inertia
def symmetric_lu(A):
    """SuperLU factorisation of the symmetric sparse ``A`` with a symmetric ordering.

    Minimum degree on ``A + A^T``, diagonal pivots (``diag_pivot_thresh=0``),
    ``SymmetricMode``: the rows are permuted as the columns, so the
    factorisation is ``P A P^T = L U`` with ``U = D L^T`` and ``D`` its
    pivots.  Raises ``RuntimeError`` ("exactly singular") for a zero pivot.
    """
    return scipy.sparse.linalg.splu(scipy.sparse.csc_matrix(A), permc_spec="MMD_AT_PLUS_A",
                                    diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def negative_pivots(lu):
    """Number of negative pivots of :func:`symmetric_lu`: the negative eigenvalues of ``A``.

    Sylvester's law of inertia: ``P A P^T = L D L^T`` has as many negative
    eigenvalues as ``D``.  Returns None if SuperLU permuted a row away from
    its column (a pivot off the diagonal), when the count does not apply.
    """
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    return int(np.count_nonzero(lu.U.diagonal() < 0.0))


def gershgorin_lower_bound(A):
    """``min_i (A_ii - sum_{j != i} |A_ij|)``: no eigenvalue of the symmetric ``A`` is below it."""
    A = scipy.sparse.csr_matrix(A)
    diagonal = A.diagonal()
    off = np.asarray(abs(A).sum(axis=1)).ravel() - np.abs(diagonal)
    return float(np.min(diagonal - off)) if A.shape[0] else 0.0


def shift_below_spectrum(A, sigma):
    """A shift ``s <= sigma`` below the spectrum of the symmetric ``A``, and the LU of ``A - s I``.

    ``sigma`` is kept if ``A - sigma I`` has no negative pivot
    (:func:`negative_pivots`, exact by the law of inertia).  Otherwise the
    lowest eigenvalue ``l`` is estimated (Lanczos, smallest algebraic) and
    ``s = l - gap`` tried with ``gap`` growing tenfold until the count is 0,
    ending at the Gershgorin bound.  Returns ``(s, lu, n_below)`` with
    ``n_below`` the number of eigenvalues below ``sigma`` (None if ``A - sigma
    I`` is exactly singular).
    """
    size = A.shape[0]
    identity = scipy.sparse.identity(size, format="csc")
    A = scipy.sparse.csc_matrix(A)
    scale = float(np.abs(A.diagonal()).max()) if size else 1.0
    scale = scale or 1.0
    floor = gershgorin_lower_bound(A) - 1e-8 * scale
    n_below, estimate, gap = None, None, max(abs(sigma), 1e-8 * scale)
    shift = sigma
    for attempt in range(40):
        try:
            lu = symmetric_lu(A - shift * identity)
            count = negative_pivots(lu)
        except RuntimeError:           # exactly singular: an eigenvalue at the shift
            lu, count = None, -1
        if count is None:
            raise RuntimeError("the symmetric factorisation pivoted off the diagonal: "
                               "cannot count the eigenvalues below the shift")
        if attempt == 0 and count >= 0:
            n_below = count
        if count == 0:
            return shift, lu, n_below
        if shift <= floor:
            break
        if estimate is None:
            estimate = _lowest_estimate(A)
            gap = max(gap, 1e-3 * abs(estimate))
        else:
            gap *= 10.0
        shift = max(min(estimate, shift) - gap, floor)
    raise RuntimeError("no shift below the spectrum found (the factorisation is unstable)")


def _lowest_estimate(A):
    """The smallest algebraic eigenvalue of ``A``, roughly (Lanczos; Gershgorin if it fails)."""
    size = A.shape[0]
    v0 = np.random.default_rng(0).standard_normal(size)
    try:
        values = scipy.sparse.linalg.eigsh(A, k=1, which="SA", v0=v0, tol=1e-6,
                                           maxiter=1000,
                                           return_eigenvectors=False)
        return float(values.min())
    except scipy.sparse.linalg.ArpackNoConvergence as err:
        if len(err.eigenvalues):
            return float(np.min(err.eigenvalues))
    return gershgorin_lower_bound(A)


def lowest_eigenpairs(A, k, sigma=None):
    """The ``k`` lowest eigenvalues (ascending) and eigenvectors of the symmetric sparse ``A``.

    Negative eigenvalues included: ARPACK's shift-invert iterations about a
    shift proved to lie below every eigenvalue (:func:`shift_below_spectrum`,
    starting from ``sigma``, default ``-1e-8`` times the largest diagonal
    entry).  ``k < A.shape[0]``.
    """
    A = scipy.sparse.csc_matrix(A)
    scale = float(np.abs(A.diagonal()).max() or 1.0)
    if sigma is None:
        sigma = -1e-8 * scale
    shift, lu, _ = shift_below_spectrum(A, sigma)
    values, vecs = _shift_invert(A, k, shift, lu)
    if values.min() < shift - 1e-10 * scale:   # would mean a wrong inertia count
        raise RuntimeError(f"eigenvalue {values.min():.3e} below the shift {shift:.3e}")
    return values, vecs


def _shift_invert(A, k, shift, lu=None):
    """ARPACK's ``k`` eigenpairs nearest ``shift`` (ascending); ``lu``: of ``A - shift I``."""
    size = A.shape[0]
    inverse = None if lu is None else scipy.sparse.linalg.LinearOperator(
        (size, size), matvec=lu.solve, dtype=float)
    v0 = np.random.default_rng(0).standard_normal(size)
    values, vecs = scipy.sparse.linalg.eigsh(A, k=k, sigma=shift, which="LM", OPinv=inverse,
                                             v0=v0)
    order = np.argsort(values)
    return values[order], vecs[:, order]


def translation_modes(n, ndim=2):
    """Orthonormal columns (``ndim N x 2``) of the two in-plane rigid translations."""
    t = np.zeros((ndim * n, 2))
    t[0::ndim, 0] = 1.0
    t[1::ndim, 1] = 1.0
    return t / np.sqrt(max(n, 1))


class Modes:
    """Vibrational modes: ``eigenvalues`` (ascending, ``omega**2``), ``vectors`` (columns or None).

    ``discs``: the user indices of the discs the rows refer to (``2 * len(discs)``
    rows ``x, y`` per disc); ``frequencies``: ``sign(l) sqrt(|l|)`` (an
    unstable mode has a negative frequency); ``dropped``: number of rigid
    translations removed.
    """

    def __init__(self, eigenvalues, vectors, discs, dropped):
        self.eigenvalues = eigenvalues
        self.vectors = vectors
        self.discs = discs
        self.dropped = dropped

    @property
    def frequencies(self):
        return np.sign(self.eigenvalues) * np.sqrt(np.abs(self.eigenvalues))

    def __len__(self):
        return len(self.eigenvalues)

    def __repr__(self):
        return (f"Modes({len(self)} modes of {len(self.discs)} discs, "
                f"{self.dropped} translations dropped)")


def vibrational_modes(atoms, n_modes=None, *, remove_rattlers=True, drop_translations=True,
                      masses=None, vectors=False, sigma=None):
    """Vibrational modes of a packing from its exact Hessian.

    Parameters
    ----------
    atoms : ase.Atoms
        With a GranularCalculator attached.
    n_modes : int, optional
        None: all eigenvalues by dense diagonalisation (refused above
        ``DENSE_LIMIT`` discs).  An integer: the ``n_modes`` lowest
        (algebraically: negative eigenvalues of an unstable packing first) by
        ``scipy.sparse.linalg.eigsh`` in shift-invert mode about a shift
        proved to lie below the spectrum (see the module docstring).
    remove_rattlers : bool
        Drop the rattlers (iteratively fewer than 3 contacts, see
        :func:`ase_granular.analysis.rattler_mask`) and their contacts; each
        rattler would otherwise add zero modes.
    drop_translations : bool
        Leave out the two rigid translations (exact zero modes of any
        periodic packing): the eigenpairs with the largest weight on them
        among those computed (with ``n_modes``, ``n_modes + 2`` are computed
        and as many dropped as the translations have weight on them, which
        is none if ``n_modes + 2`` negative eigenvalues lie below them); the
        count returned is then ``n_modes`` (or ``2 N' - 2``).
    masses : array of N positive floats, optional
        None: unit masses (the eigenvalues are ``omega**2`` of the Hessian
        itself); else the dynamical matrix ``M^-1/2 H M^-1/2``.
    vectors : bool
        Keep the eigenvectors.
    sigma : float, optional
        None (default): the lowest modes, as above; the first shift tried is
        slightly below 0 (``-1e-8`` times the largest diagonal entry), kept
        if nothing lies below it (a stable packing).  A number: the
        ``n_modes`` eigenvalues *nearest* ``sigma`` instead (ARPACK's
        shift-invert mode), to look at a window of the spectrum.

    Returns
    -------
    Modes
    """
    n = len(atoms)
    keep = ~rattler_mask(atoms) if remove_rattlers else np.ones(n, dtype=bool)
    H = hessian_matrix(atoms.calc, atoms, ndim=2, discs=keep)
    discs = np.flatnonzero(keep)
    size = H.shape[0]
    if masses is not None:
        masses = np.asarray(masses, dtype=float)
        if masses.shape != (n,) or not np.all(masses > 0):
            raise ValueError(f"masses must be {n} positive numbers")
        w = np.repeat(1.0 / np.sqrt(masses[discs]), 2)
        H = scipy.sparse.diags(w) @ H @ scipy.sparse.diags(w)
        trans = np.zeros((size, 2))
        trans[0::2, 0] = 1.0 / w[0::2]
        trans[1::2, 1] = 1.0 / w[1::2]
        trans /= np.linalg.norm(trans, axis=0)
    else:
        trans = translation_modes(len(discs))
    extra = 2 if drop_translations else 0
    if size == 0:
        return Modes(np.zeros(0), np.zeros((0, 0)) if vectors else None, discs, 0)
    if n_modes is None:
        if len(discs) > DENSE_LIMIT:
            raise ValueError(f"{len(discs)} discs: too many for dense diagonalisation "
                             f"(limit {DENSE_LIMIT}); pass n_modes")
        if vectors or drop_translations:
            values, vecs = scipy.linalg.eigh(H.toarray())
        else:
            values, vecs = scipy.linalg.eigh(H.toarray(), eigvals_only=True), None
    else:
        if not (isinstance(n_modes, (int, np.integer)) and 0 < n_modes):
            raise ValueError(f"n_modes must be a positive integer, got {n_modes!r}")
        want = int(n_modes) + extra
        if want >= size:
            raise ValueError(f"n_modes={n_modes} leaves no room for eigsh "
                             f"(matrix size {size}); use n_modes=None")
        if sigma is None:
            values, vecs = lowest_eigenpairs(H, want)
        else:
            values, vecs = _shift_invert(H.tocsc(), want, float(sigma))
    dropped = 0
    if drop_translations and len(values) >= 2:
        weight = np.sum((trans.T @ vecs) ** 2, axis=0)
        # dense: all modes, the translations' weight sums to 2; sparse: as many as captured
        n_drop = 2 if n_modes is None else int(np.clip(np.rint(weight.sum()), 0, 2))
        drop = np.argsort(weight)[len(weight) - n_drop:]
        keep_modes = np.setdiff1d(np.arange(len(values)), drop)
        if n_modes is not None:
            if sigma is None:           # the lowest n_modes of the rest
                keep_modes = keep_modes[:n_modes]
            else:                       # the n_modes nearest sigma
                near = np.argsort(np.abs(values[keep_modes] - sigma), kind="stable")[:n_modes]
                keep_modes = np.sort(keep_modes[near])
        values, vecs = values[keep_modes], vecs[:, keep_modes]
        dropped = 2
    return Modes(values, vecs if vectors else None, discs, dropped)


def density_of_states(frequencies, bins=50, range=None):
    """Histogram ``D(omega)`` of mode frequencies, normalised to unit area.

    Returns ``(centres, density)``; ``bins`` and ``range`` as in
    ``numpy.histogram``.  ``D`` integrates to 1 over the range.
    """
    frequencies = np.asarray(frequencies, dtype=float)
    density, edges = np.histogram(frequencies, bins=bins, range=range, density=True)
    return 0.5 * (edges[1:] + edges[:-1]), density

"""Vibrational modes and the density of states of a packing, from its exact Hessian.

Layer: analysis, on :func:`ase_granular.hessian.hessian_matrix` and
:mod:`ase_granular.linalg`.  With unit masses the eigenvalues are the squared
angular frequencies ``omega**2``; with masses ``m_i`` those of the dynamical
matrix ``M^-1/2 H M^-1/2``.  Rattlers add zero modes and are removed by
default, and the two rigid translations of a periodic packing, exact zero
modes, are dropped by default.

``vibrational_modes(atoms, n_modes=k)`` returns the ``k`` lowest eigenvalues,
negative ones included (an unstable packing, a saddle of the energy), by
ARPACK's shift-invert mode about a shift *proved* to lie below the spectrum
(:func:`ase_granular.linalg.shift_below_spectrum`): the negative pivots of a
factor of ``H - sigma I`` with diagonal pivots count the eigenvalues below
``sigma`` (Sylvester's law of inertia), the shift moves down (a Lanczos
estimate, then the Gershgorin bound) until there are none, and the same
factor serves the iterations.  Derivation: ``docs/theory.md``, section
"Counting negative eigenvalues: Sylvester's law of inertia".
"""
import numpy as np
import scipy.linalg
import scipy.sparse

from .analysis import rattler_mask
from .hessian import hessian_matrix
from .linalg import nearest_eigenpairs, lowest_eigenpairs

#: most discs :func:`vibrational_modes` diagonalises densely (``n_modes=None``)
DENSE_LIMIT = 2048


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
        proved to lie below the spectrum (:func:`ase_granular.linalg.shift_below_spectrum`).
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
            values, vecs = nearest_eigenpairs(H.tocsc(), want, float(sigma))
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

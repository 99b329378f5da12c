"""A stability certificate of a packing at fixed pressure: the inertia of the extended Hessian.

Layer: analysis, on :mod:`ase_granular.elasticity` (the affine strain blocks
and the non-affine response) and :mod:`ase_granular.linalg` (the
factorisation and its inertia).

A packing is jammed at the 2D pressure ``p`` if it is a strict local minimum
of the enthalpy ``E + p A`` over the backbone positions *and* the in-plane
cell.  :func:`certify` factorises the Hessian of the enthalpy over both: the
backbone discs (rattlers removed with their contacts, one disc pinned for the
two translations, as the moduli and Newton do) and the three cell strains
``e = (e_xx, e_yy, e_xy)`` of the cell's deformation ``H -> H (I + e)``,
``I + e = [[1 + e_xx, 0], [e_xy, 1 + e_yy]]`` (rows, as ASE; ``a1`` stays
along x; ``e_xy`` is the simple shear that changes the tilt, the cell
coordinates of :class:`ase_granular.optimize.FIRE` at fixed pressure).  The
factor's negative pivots count the negative eigenvalues (Sylvester's law of
inertia); the strain rows come last, so their three pivots are those of the
Schur complement ``S = K_ee - Xi^T H^-1 Xi``, the stiffness of the cell with
the discs relaxed at fixed pressure.

Blocks (``docs/theory.md``, "The enthalpy's extended Hessian"):
``H`` the backbone Hessian (:func:`ase_granular.hessian.hessian_matrix`),
``Xi`` the mixed block and ``A C_Born`` the strain-strain block of the
Lagrangian strain (:func:`ase_granular.elasticity.affine_part`), to which
the displacement-gradient parametrisation adds the stress terms ``T`` and
the enthalpy its area term ``p d2A/de2``.

The Hessian is a stability test of a stationary point: at a fixed-shape jam
the cell is not at one (its stress is not ``-p I``: ``stress_residual``),
and the enthalpy changes to first order under a cell strain; the inertia
then tells the curvature, not the slope.
"""
import numbers
from typing import NamedTuple, Optional

import numpy as np
import scipy.sparse

from .analysis import bucklers as network_bucklers
from .analysis import contact_network, isostatic_contacts, stable_contacts
from .analysis import rattlers as network_rattlers
from .calculator import granular_calculator
from .cell import planar_area
from .elasticity import affine_part, nonaffine_response
from .hessian import hessian_matrix
from .ldl import disc_ordering
from .linalg import factorise, pinned

#: a pivot within this fraction of the largest pivot magnitude counts as (near) zero
ZERO_PIVOT = 1e-10

VERDICTS = ("jammed", "shear-unstable", "not jammed")


class Inertia(NamedTuple):
    """Eigenvalue counts of the extended Hessian, translations removed
    (``2 (n_backbone - 1) + 3`` in all; 3 without a backbone): ``negative``,
    ``zero`` (pivots within :data:`ZERO_PIVOT` of the largest, of either sign),
    ``positive``."""

    negative: int
    zero: int
    positive: int


class Certificate(NamedTuple):
    """The result of :func:`certify`.

    ``verdict``: ``"jammed"`` (the extended Hessian is positive definite),
    ``"shear-unstable"`` (the backbone's own Hessian is positive definite but a
    cell direction is not: a negative or zero pivot among the strain rows), or
    ``"not jammed"`` (no backbone, or its Hessian has a negative or zero pivot).
    ``inertia`` of the extended Hessian (None if a factorisation met an exact
    zero pivot); ``backbone`` the inertia of the backbone block alone
    (translations removed; None without a backbone).  ``schur`` the Schur
    complement of the strain block over the area (3 x 3, energy per area: at
    an isotropic stress its shear entry is Wallace's ``C66``; without a
    backbone the strain block itself), ``lowest`` its lowest eigenvalue and
    ``direction`` the unit strain ``(e_xx, e_yy, e_xy)`` of it, its largest
    component positive (all three None if the backbone's factorisation met an
    exact zero pivot).  ``moduli`` the relaxed moduli of ``schur``
    (:func:`cell_moduli`; None with it).  The contact count: ``n_contacts``
    between backbone discs, against ``isostatic`` (a dict: the fewest contacts
    of a stable packing of ``n_backbone`` discs with the cell shape ``"fixed"``
    and ``"free"``, :func:`ase_granular.analysis.isostatic_contacts`);
    ``rattlers`` and ``bucklers`` (masks over every disc,
    :func:`ase_granular.analysis.rattlers` and :func:`~ase_granular.analysis.bucklers`).
    ``max_force`` the largest residual force on a disc and ``min_contact_force``
    the smallest contact force between backbone discs (their ratio
    :attr:`force_balance`).  With positions in double-double
    (``positions_lo``) the contacts, their forces, the Hessian and the affine
    terms all come from the double-double overlaps (:mod:`ase_granular.extended`),
    so the certificate holds at that precision.  ``pressure`` the ``p`` of the enthalpy, ``stress_residual``
    ``s + p I`` in Voigt order (2D stress, energy per area: zero at a
    stationary point of the enthalpy), ``n_backbone`` the discs kept.
    """

    verdict: str
    inertia: Optional[Inertia]
    backbone: Optional[Inertia]
    schur: Optional[np.ndarray]
    lowest: Optional[float]
    direction: Optional[np.ndarray]
    pressure: float
    stress_residual: np.ndarray
    n_backbone: int
    moduli: Optional[dict] = None
    n_contacts: int = 0
    isostatic: Optional[dict] = None
    rattlers: Optional[np.ndarray] = None
    bucklers: Optional[np.ndarray] = None
    max_force: Optional[float] = None
    min_contact_force: Optional[float] = None

    @property
    def force_balance(self):
        """``max_force / min_contact_force``: the largest residual force against the weakest
        force the backbone holds (inf without a backbone contact).  Far below 1 the
        weakest contact is resolved; the certificate tests a stationary point only to
        this ratio."""
        if not self.min_contact_force:
            return float("inf")
        return self.max_force / self.min_contact_force

    @property
    def excess_contacts(self):
        """``n_contacts - isostatic``, a dict over the cell counts ``"fixed"`` and ``"free"``."""
        return {cell: self.n_contacts - n for cell, n in self.isostatic.items()}


#: the unit strains ``(e_xx, e_yy, e_xy)`` of a dilation and of a pure shear along the axes
DILATION = np.array([1.0, 1.0, 0.0])
PURE_SHEAR = np.array([1.0, -1.0, 0.0])


def cell_moduli(schur):
    """The moduli of the relaxed cell stiffness ``schur`` (3 x 3 per area, strains
    ``(e_xx, e_yy, e_xy)``): a dict of

    - ``B = d S d / 4`` (``d`` :data:`DILATION`), the bulk modulus at fixed shape;
    - ``G = S_xy,xy``, simple shear ``x -> x + gamma y`` at fixed volume, and
      ``G_pure = s S s / 4`` (``s`` :data:`PURE_SHEAR`), pure shear along the
      axes at fixed volume;
    - ``G_p``: simple shear at fixed pressure with the cell's size and aspect
      (``e_xx``, ``e_yy``) relaxed, the Schur complement of ``S`` over them;
      ``G_pure_p``: pure shear at fixed pressure with the size relaxed.

    At a stationary point of the enthalpy (stress ``-p I``) ``G``, ``G_pure``
    and ``B`` equal :func:`ase_granular.elasticity.elastic_constants`' ``G``,
    ``pure_shear_modulus`` and ``B``; ``G_p`` and ``G_pure_p`` are the
    small-strain slopes of shear at fixed pressure (``docs/theory.md``, "The
    enthalpy's extended Hessian").  Energy per area.
    """
    S = 0.5 * (np.asarray(schur, dtype=float) + np.asarray(schur, dtype=float).T)
    d, s = DILATION, PURE_SHEAR
    size = S[:2, :2]
    shear_size = S[:2, 2]
    dd = float(d @ S @ d)
    return {"B": 0.25 * dd,
            "G": float(S[2, 2]),
            "G_pure": 0.25 * float(s @ S @ s),
            "G_p": float(S[2, 2] - shear_size @ np.linalg.solve(size, shear_size)),
            "G_pure_p": 0.25 * float(s @ S @ s - (s @ S @ d) ** 2 / dd)}


def strain_stress_terms(sigma):
    """``T / A``: the second-order part of the Lagrangian strain in the displacement gradient,
    weighted by the stress (``sum_I sigma_I d2 eta_I / de2``, Voigt ``(xx, yy, xy)``).

    ``eta_xx = e_xx + e_xx^2/2``, ``eta_yy = e_yy + (e_yy^2 + e_xy^2)/2``,
    ``2 eta_xy = e_xy (1 + e_xx)`` for ``I + e = [[1 + e_xx, 0], [e_xy, 1 + e_yy]]``.
    """
    sxx, syy, sxy = sigma[0, 0], sigma[1, 1], sigma[0, 1]
    return np.array([[sxx, 0.0, sxy],
                     [0.0, syy, 0.0],
                     [sxy, 0.0, syy]])


#: ``(1/A) d2A/de2`` of ``A(e) = A0 det(I + e) = A0 (1 + e_xx)(1 + e_yy)``
AREA_CURVATURE = np.array([[0.0, 1.0, 0.0],
                           [1.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0]])


def enthalpy_strain_block(born, sigma, pressure):
    """``(1/A) d2(E + pA)/de2`` at fixed disc displacements (Voigt, energy per area):
    the Born term, the stress terms (:func:`strain_stress_terms`) and ``p`` times
    :data:`AREA_CURVATURE`."""
    return born + strain_stress_terms(sigma) + pressure * AREA_CURVATURE


def _counts(pivots, scale, removed_positive=0):
    zero = np.abs(pivots) <= ZERO_PIVOT * scale
    negative = int(np.count_nonzero((pivots < 0) & ~zero))
    positive = int(np.count_nonzero((pivots > 0) & ~zero)) - removed_positive
    return Inertia(negative, int(np.count_nonzero(zero)), positive)


def _signed(v):
    """The unit vector ``v`` with its largest component positive (one sign for a direction)."""
    return v if v[np.argmax(np.abs(v))] > 0 else -v


def certify(atoms, pressure=None) -> Certificate:
    """Certify ``atoms`` as jammed at the 2D pressure ``pressure`` (default: its backbone's own).

    See the module docstring for the matrix and :class:`Certificate` for the
    result.  ``atoms`` (with a GranularCalculator, best relaxed: the Hessian
    tests a stationary point) is not changed.
    """
    granular_calculator(atoms)              # a TypeError naming the fix, if not ours
    if pressure is not None:
        if isinstance(pressure, bool) or not isinstance(pressure, numbers.Real):
            raise TypeError(f"pressure must be a real number or None, got {pressure!r}")
        pressure = float(pressure)
        if not np.isfinite(pressure):
            raise ValueError(f"pressure must be finite, got {pressure}")
    network = contact_network(atoms)
    rattler = network_rattlers(network)
    keep = ~rattler
    n_kept = int(np.count_nonzero(keep))
    born, sigma, xi = affine_part(atoms, keep)
    area = planar_area(granular_calculator(atoms).pair_view(atoms).cell)
    p = float(-0.5 * np.trace(sigma)) if pressure is None else pressure
    residual = np.array([sigma[0, 0] + p, sigma[1, 1] + p, sigma[0, 1]])
    K = enthalpy_strain_block(born, sigma, p)          # per area
    common = dict(pressure=p, stress_residual=residual, n_backbone=n_kept,
                  n_contacts=stable_contacts(network, rattler),
                  isostatic={cell: isostatic_contacts(n_kept, cell) for cell in ("fixed", "free")},
                  rattlers=rattler, bucklers=network_bucklers(network, rattler),
                  **_force_balance(atoms, network, rattler))
    if n_kept < 2:                           # no backbone: the cell block alone
        values, vectors = np.linalg.eigh(K)
        scale = max(float(np.abs(values).max()), np.finfo(float).tiny)
        return Certificate("not jammed", _counts(values, scale), None, K, float(values[0]),
                           _signed(vectors[:, 0]), moduli=_moduli(K), **common)
    H = pinned(hessian_matrix(granular_calculator(atoms), atoms, ndim=2, discs=keep))
    m = 2 * n_kept
    # one factorisation, of the extended matrix with the strain rows last: its first m
    # pivots are those of the pinned backbone Hessian, its last three those of the
    # Schur complement S, and the last three rows of its inverse are S^-1
    # (the strains scaled by sqrt(A): the strain block is then K itself, of the size of
    # the Hessian's entries, and SuperLU keeps its diagonal pivots; a congruence, so
    # the inertia is unchanged, and the inverse's last rows are S^-1)
    extended = bordered(H, xi.reshape(m, 3) / np.sqrt(area), K)
    order = np.concatenate([disc_ordering(H.indptr, H.indices, 2), m + np.arange(3)])
    whole = factorise(extended, order)
    if whole.breakdown:                      # a zero pivot: in the backbone, or in the cell
        return _broken_down(atoms, H, K, keep, common)
    pivots = whole.pivots
    backbone = _counts(pivots[:m], float(np.abs(pivots[:m]).max()), removed_positive=2)
    unit = np.zeros((m + 3, 3))
    unit[m:] = np.eye(3)
    schur = np.linalg.inv(whole.solve(unit)[m:])
    schur = 0.5 * (schur + schur.T)
    cell = _counts(pivots[m:], max(float(np.abs(schur).max()), np.finfo(float).tiny))
    inertia = Inertia(*(int(a + b) for a, b in zip(backbone, cell)))
    values, vectors = np.linalg.eigh(schur)
    if backbone.negative or backbone.zero:
        verdict = "not jammed"
    elif inertia.negative or inertia.zero:
        verdict = "shear-unstable"
    else:
        verdict = "jammed"
    return Certificate(verdict, inertia, backbone, schur, float(values[0]),
                       _signed(vectors[:, 0]), moduli=_moduli(schur), **common)


def _force_balance(atoms, network, rattler):
    """``max_force`` and ``min_contact_force`` of :class:`Certificate`."""
    forces = atoms.get_forces()[:, :2]
    backbone = ~(rattler[network.i] | rattler[network.j]) & (network.i != network.j)
    return {"max_force": float(np.sqrt(np.einsum("ij,ij->i", forces, forces).max(initial=0.0))),
            "min_contact_force": float(network.force[backbone].min(initial=np.inf))
            if backbone.any() else 0.0}


def bordered(H, X, K):
    """The CSR matrix ``[[H, X], [X^T, K]]`` of a sparse square ``H`` (CSR, its indices
    sorted) bordered by a dense ``m x k`` block ``X`` and a dense ``k x k`` ``K``, built
    directly (scipy's ``bmat`` goes through COO and costs as much as a small
    factorisation)."""
    H = scipy.sparse.csr_matrix(H)
    m, k = X.shape
    lengths = np.diff(H.indptr)
    indptr = np.empty(m + k + 1, dtype=np.int64)
    indptr[:m + 1] = H.indptr + k * np.arange(m + 1)
    indptr[m + 1:] = indptr[m] + (m + k) * np.arange(1, k + 1)
    indices = np.empty(indptr[-1], dtype=np.int64)
    data = np.empty(indptr[-1])
    starts = indptr[:m]
    # each of H's rows, then its k border columns
    within = np.arange(H.nnz) - np.repeat(H.indptr[:-1], lengths)
    at = np.repeat(starts, lengths) + within
    indices[at], data[at] = H.indices, H.data
    border = (starts + lengths)[:, None] + np.arange(k)
    indices[border] = m + np.arange(k)
    data[border] = X
    tail = indptr[m]
    indices[tail:] = np.tile(np.arange(m + k), k)
    data[tail:] = np.concatenate([X.T, K], axis=1).ravel()
    return scipy.sparse.csr_matrix((data, indices, indptr), shape=(m + k, m + k))


def _broken_down(atoms, H, K, keep, common):
    """The certificate where the extended factorisation met an exact zero pivot: the
    backbone's own factorisation tells where (``not jammed`` if there), else the
    Schur complement from its solves (``shear-unstable``, an exactly singular cell
    direction; no inertia)."""
    factor = factorise(H)
    if factor.breakdown:
        return Certificate("not jammed", None, None, None, None, None, **common)
    backbone = _counts(factor.pivots, float(np.abs(factor.pivots).max()), removed_positive=2)
    response = nonaffine_response(atoms, np.eye(3), keep,
                                  solve=lambda rhs: (factor.solve(rhs), True), check=False)
    schur = K - response.relaxation()
    values, vectors = np.linalg.eigh(schur)
    verdict = "not jammed" if backbone.negative or backbone.zero else "shear-unstable"
    return Certificate(verdict, None, backbone, schur, float(values[0]),
                       _signed(vectors[:, 0]), moduli=_moduli(schur), **common)


def _moduli(schur):
    """:func:`cell_moduli`, or None where a relaxed direction has no stiffness to divide by."""
    try:
        with np.errstate(all="raise"):
            return cell_moduli(schur)
    except (np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError):
        return None

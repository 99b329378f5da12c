"""Elastic constants of relaxed 2D packings: affine (Born) part and non-affine relaxation.

Layer: analysis, on the calculator's pair view and :mod:`ase_granular.hessian`.
Conventions: a strain takes positions and cell as ``x -> x F``, ``F = I + e``
(rows, as ASE; ``e_ab = du_b / dx_a``, simple shear ``e_yx = gamma``); Voigt
order ``(eta_xx, eta_yy, 2 eta_xy)`` of the Lagrangian strain; stresses and
moduli 2D, energy per area, ASE's sign (``sigma = stress * Lz``).

:func:`elastic_constants` returns the Born term, the relaxation
``(1/A) Xi^T H^+ Xi``, the energy tensor (their difference: the second
derivative of the relaxed energy per area) and, as "the" elastic constants
(``tensor``, ``voigt``, ``C11`` ...), Wallace's stress-strain coefficients of
the pre-stressed state; ``response`` and ``simple_shear_slope`` answer a
general displacement gradient.  Rattlers are removed with their contacts;
:func:`nonaffine_response` solves ``H u = -Xi e`` on the backbone, by default
with one disc pinned and one factorisation shared by the strain columns
(:func:`ase_granular.linalg.solve_translation_free`).

Promise (``check=True``, the default): numbers only for a stable
equilibrium.  :class:`NotRelaxed` if the residual force on a backbone disc
exceeds :data:`FORCE_BALANCE_TOLERANCE` (``force_tolerance``) times the
backbone's median contact force;
:class:`~ase_granular.linalg.UnstablePacking` if the pinned backbone Hessian
has a negative pivot (a saddle: Sylvester's law of inertia counts its
negative eigenvalues) or zero modes beyond the translations.

Derivation: ``docs/theory.md``, sections "Elastic constants" and "The two
translations, and pinning one disc"; the tolerance: ``docs/performance.md``,
"The force-balance tolerance of the moduli".
"""
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .analysis import contact_network
from .calculator import granular_calculator
from .analysis import rattlers as network_rattlers
from .hessian import contact_stiffness, disc_index, hessian_matrix
from .jit import inline, jit
from .kernels import carries_overlaps, entry_vector
from .linalg import UnstablePacking  # noqa: F401 (raised by elastic_constants: caught from here)
from .linalg import best_connected, solve_translation_free


#: Voigt order of the strain and stress components: (a, b) of xx, yy, xy
VOIGT = ((0, 0), (1, 1), (0, 1))
#: largest residual force on a backbone disc, in units of the backbone's median contact
#: force, for which :func:`elastic_constants` computes moduli (``docs/performance.md``,
#: "The force-balance tolerance of the moduli")
FORCE_BALANCE_TOLERANCE = 1e-3
class NotRelaxed(ValueError):
    """The packing is not in mechanical equilibrium: its moduli would mean nothing."""


@dataclass(frozen=True)
class ForceBalance:
    """Residual forces of a set of discs from their contacts with each other.

    ``ratio = residual / median_force``: ``residual`` the largest residual
    force on one of the discs (on ``disc``, a user index, -1 if none),
    ``median_force`` the median force of the contacts counted (0 if none,
    then ``ratio = 0``).
    """

    ratio: float
    residual: float
    disc: int
    median_force: float


def force_balance(network, keep=None) -> ForceBalance:
    """How far the discs ``keep`` (mask, default all) are from balance under their own contacts.

    Sums, for each kept disc, the forces of its contacts with kept discs in
    ``network`` (a :class:`~ase_granular.analysis.ContactNetwork`); contacts
    with a left-out disc are not counted (the moduli leave them out), a
    contact with a disc's own image adds nothing.  See :class:`ForceBalance`.
    """
    n = network.n_discs
    keep = np.ones(n, dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    counted = keep[network.i] & keep[network.j]
    if not counted.any():
        return ForceBalance(0.0, 0.0, -1, 0.0)
    i, j, force = network.i[counted], network.j[counted], network.force[counted]
    distance = network.distance[counted]
    scale = np.divide(force, distance, out=np.zeros_like(force), where=distance > 0.0)
    push = network.branch[counted] * scale[:, None]          # the force on j
    total = np.empty((n, 2))
    for c in range(2):
        total[:, c] = (np.bincount(j, push[:, c], minlength=n)
                       - np.bincount(i, push[:, c], minlength=n))
    magnitude = np.where(keep, np.hypot(total[:, 0], total[:, 1]), 0.0)
    disc = int(np.argmax(magnitude))
    median = float(np.median(force))
    return ForceBalance(float(magnitude[disc]) / median, float(magnitude[disc]), disc, median)


@jit
def affine_terms(pairs, index, n_kept):
    """Born sums, stress sums and the affine forces ``Xi`` over the contacts of kept discs.

    Returns ``(born, tau, xi)``: ``born`` the 5 distinct components
    ``[xxxx, xxxy, xxyy, xyyy, yyyy]`` of ``sum (d^2 phi'' - d phi') n n n n``;
    ``tau = [xx, yy, xy]`` of ``sum phi' d n n`` (area times the stress, ASE
    sign); ``xi`` (``n_kept x 2 x 3``) the mixed derivatives
    ``d2E / du_i d eta_I`` (``I`` = xx, yy, 2xy) by row block ``index[user]``.
    Contacts with a left-out disc (``index = -1``) are skipped; self-image
    contacts enter ``born`` and ``tau`` only.
    """
    born = np.zeros(5)
    tau = np.zeros(3)
    xi = np.zeros((n_kept, 2, 3))
    if carries_overlaps(pairs):     # one copy of the loop for each: see entry_geometry
        _affine_sums(pairs, index, born, tau, xi, True)
    else:
        _affine_sums(pairs, index, born, tau, xi, False)
    return born, tau, xi


@inline
def _affine_sums(pairs, index, born, tau, xi, given):
    """The sums of :func:`affine_terms` (``given`` a constant: the view's own overlaps)."""
    order, radii, k, alpha = pairs.order_n, pairs.radius_n, pairs.k, pairs.alpha
    overlap_p, vector_pc = pairs.overlap_p, pairs.vector_pc
    for p in range(pairs.i_p.shape[0]):
        i, j, dx, dy = entry_vector(pairs, vector_pc, given, p)
        a = index[order[i]]
        b = index[order[j]]
        if a < 0 or b < 0:
            continue
        d, phi1, phi2 = contact_stiffness(overlap_p, given, p, dx, dy, radii[i] + radii[j], k,
                                          alpha)
        if d < 0.0:
            continue
        nx = dx / d
        ny = dy / d
        cb = (phi2 * d - phi1) * d
        nxx = nx * nx
        nyy = ny * ny
        nxy = nx * ny
        born[0] += cb * nxx * nxx
        born[1] += cb * nxx * nxy
        born[2] += cb * nxx * nyy
        born[3] += cb * nxy * nyy
        born[4] += cb * nyy * nyy
        t = phi1 * d
        tau[0] += t * nxx
        tau[1] += t * nyy
        tau[2] += t * nxy
        if i == j:
            continue
        g = (phi2 - phi1 / d) * d
        x0 = g * nxx * nx + 2.0 * phi1 * nx      # c = x; ab = xx, yy, xy
        x1 = g * nyy * nx
        x2 = g * nxy * nx + phi1 * ny
        y0 = g * nxx * ny                        # c = y
        y1 = g * nyy * ny + 2.0 * phi1 * ny
        y2 = g * nxy * ny + phi1 * nx
        xi[b, 0, 0] += x0
        xi[b, 0, 1] += x1
        xi[b, 0, 2] += x2
        xi[b, 1, 0] += y0
        xi[b, 1, 1] += y1
        xi[b, 1, 2] += y2
        xi[a, 0, 0] -= x0
        xi[a, 0, 1] -= x1
        xi[a, 0, 2] -= x2
        xi[a, 1, 0] -= y0
        xi[a, 1, 1] -= y1
        xi[a, 1, 2] -= y2


# ------------------------------------------------------------------ tensors
def voigt_to_tensor(c):
    """3x3 Voigt matrix (xx, yy, xy; engineering shear) -> 2x2x2x2 tensor."""
    t = np.empty((2, 2, 2, 2))
    for a in range(2):
        for b in range(2):
            for cc in range(2):
                for d in range(2):
                    t[a, b, cc, d] = c[_voigt_index(a, b), _voigt_index(cc, d)]
    return t


def tensor_to_voigt(t):
    """2x2x2x2 tensor -> 3x3 Voigt matrix (rows stress xx, yy, xy; columns xx, yy, xy)."""
    return np.array([[t[a, b, c, d] for (c, d) in VOIGT] for (a, b) in VOIGT])


def _voigt_index(a, b):
    return a if a == b else 2


def _born_voigt(born):
    xxxx, xxxy, xxyy, xyyy, yyyy = born
    return np.array([[xxxx, xxyy, xxxy],
                     [xxyy, yyyy, xyyy],
                     [xxxy, xyyy, xxyy]])


def stress_strain_tensor(energy_tensor, sigma):
    """Wallace's stress-strain coefficients ``d sigma_ab / d eps_cd`` (symmetric strain).

    ``energy_tensor`` 2x2x2x2 (energy per area per strain squared), ``sigma``
    2x2 Cauchy stress (energy per area, ASE sign).
    """
    I = np.eye(2)
    return (energy_tensor
            + 0.5 * (np.einsum("ac,bd->abcd", sigma, I) + np.einsum("bc,ad->abcd", sigma, I)
                     + np.einsum("ad,bc->abcd", sigma, I) + np.einsum("bd,ac->abcd", sigma, I))
            - np.einsum("ab,cd->abcd", sigma, I))


def displacement_gradient_response(energy_tensor, sigma):
    """``d sigma_ab / d e_cd`` for a displacement gradient ``e`` (``x -> x (I + e)``)."""
    I = np.eye(2)
    return (energy_tensor + np.einsum("ad,bc->abcd", I, sigma)
            + np.einsum("bd,ac->abcd", I, sigma) - np.einsum("ab,cd->abcd", sigma, I))


@dataclass(frozen=True)
class ElasticConstants:
    """2D elastic constants of a packing (energy per area), ``docs/theory.md``, "Elastic constants".

    Voigt matrices are 3x3 over ``(xx, yy, xy)``, engineering shear strain.
    """

    born: np.ndarray            # (1/A) d2E/deta2, affine
    relaxation: np.ndarray      # (1/A) Xi^T H^+ Xi
    sigma: np.ndarray           # 2x2 Cauchy stress of the backbone (energy / area)
    area: float
    n_backbone: int
    rattlers: np.ndarray = field(repr=False)   # boolean mask

    @property
    def energy_voigt(self):
        """``(1/A) d2E_relaxed / d eta2`` (Voigt, symmetric)."""
        return self.born - self.relaxation

    @property
    def energy_tensor(self):
        return voigt_to_tensor(self.energy_voigt)

    @property
    def tensor(self):
        """Stress-strain coefficients ``d sigma_ab / d eps_cd`` (relaxed), 2x2x2x2."""
        return stress_strain_tensor(self.energy_tensor, self.sigma)

    @property
    def voigt(self):
        """``tensor`` as a Voigt matrix: rows stress, columns strain."""
        return tensor_to_voigt(self.tensor)

    @property
    def affine_voigt(self):
        """Stress-strain coefficients without relaxation (discs moved affinely)."""
        return tensor_to_voigt(stress_strain_tensor(voigt_to_tensor(self.born), self.sigma))

    @property
    def response(self):
        """``d sigma_ab / d e_cd`` for a general displacement gradient (relaxed)."""
        return displacement_gradient_response(self.energy_tensor, self.sigma)

    # named components of `voigt` (row = stress, column = strain)
    C11 = property(lambda self: self.voigt[0, 0])
    C22 = property(lambda self: self.voigt[1, 1])
    C12 = property(lambda self: self.voigt[0, 1])
    C21 = property(lambda self: self.voigt[1, 0])
    C66 = property(lambda self: self.voigt[2, 2])
    C16 = property(lambda self: self.voigt[0, 2])
    C61 = property(lambda self: self.voigt[2, 0])
    C26 = property(lambda self: self.voigt[1, 2])
    C62 = property(lambda self: self.voigt[2, 1])

    @property
    def pressure(self):
        """2D pressure ``-(sigma_xx + sigma_yy) / 2`` of the backbone."""
        return float(-0.5 * np.trace(self.sigma))

    @property
    def shear_modulus(self):
        """``G = C66``: simple shear along x (stress-strain, relaxed)."""
        return float(self.C66)

    G = shear_modulus

    @property
    def pure_shear_modulus(self):
        """``(C11 + C22 - C12 - C21) / 4``: pure shear along the axes."""
        v = self.voigt
        return float(0.25 * (v[0, 0] + v[1, 1] - v[0, 1] - v[1, 0]))

    @property
    def mean_shear_modulus(self):
        """Mean of the simple and pure shear moduli (the orientational average)."""
        return 0.5 * (self.shear_modulus + self.pure_shear_modulus)

    @property
    def bulk_modulus(self):
        """``B = (C11 + C22 + C12 + C21) / 4 = -dp / d ln A`` (relaxed)."""
        v = self.voigt
        return float(0.25 * (v[0, 0] + v[1, 1] + v[0, 1] + v[1, 0]))

    B = bulk_modulus

    @property
    def simple_shear_slope(self):
        """``d sigma_xy / d gamma`` of a quasistatic simple shear ``x -> x + gamma y``."""
        return float(self.response[0, 1, 1, 0])

    def as_dict(self):
        """Scalars: moduli, Voigt components, pressure, backbone size."""
        out = {name: float(getattr(self, name)) for name in
               ("C11", "C22", "C12", "C21", "C66", "C16", "C61", "C26", "C62")}
        out.update(G=self.shear_modulus, G_pure=self.pure_shear_modulus,
                   G_mean=self.mean_shear_modulus, B=self.bulk_modulus,
                   simple_shear_slope=self.simple_shear_slope, pressure=self.pressure,
                   n_backbone=self.n_backbone, n_rattlers=int(np.count_nonzero(self.rattlers)))
        return out


def affine_part(atoms, discs=None):
    """The affine terms of the contacts between ``discs`` (default: all).

    Returns ``(born, sigma, xi)``: ``born`` the Born term ``(1/A) d2E / d eta2``
    (3x3 Voigt, energy / area), ``sigma`` the 2x2 stress of those contacts
    (energy / area, ASE sign), ``xi`` the mixed derivatives
    ``d2E / du_i d eta_I`` (``len(discs) x 2 x 3``; row ``2 q + c`` of the
    flattened ``(2 len(discs)) x 3`` matrix matches the Hessian's rows).
    Valid for any configuration, relaxed or not.
    """
    index, kept = disc_index(len(atoms), discs)
    pairs = granular_calculator(atoms).pair_view(atoms)
    area = abs(np.linalg.det(pairs.cell))
    born, tau, xi = affine_terms(pairs, index, len(kept))
    sigma = np.array([[tau[0], tau[2]], [tau[2], tau[1]]]) / area
    return _born_voigt(born) / area, sigma, xi


class LinearResponse(NamedTuple):
    """The first-order response of a minimum to strains (:func:`nonaffine_response`).

    ``born`` (3 x 3 Voigt) and ``sigma`` (2 x 2) per area, ``xi`` the affine
    forces (``n_kept x 2 x 3``), ``keep`` the discs kept, ``area``; ``u``
    (``n_kept x 2 x m``) the non-affine displacements ``-H^-1 Xi e`` of the
    ``m`` strains asked for (zero where the solve failed); ``solved`` whether
    every one was solved.
    """

    born: np.ndarray
    sigma: np.ndarray
    xi: np.ndarray
    u: np.ndarray
    keep: np.ndarray
    area: float
    solved: bool

    def relaxation(self):
        """``Xi^T H^-1 Xi / A`` (3 x 3, symmetrised): of the responses to the three unit
        strains (``strains = np.eye(3)``), the relaxation of the elastic constants."""
        X = self.xi.reshape(-1, 3)
        if self.u.shape[2] != 3:
            raise ValueError("the relaxation needs the responses to the three unit strains: "
                             "nonaffine_response(atoms, np.eye(3), ...)")
        R = -X.T @ self.u.reshape(len(X), 3) / self.area
        return 0.5 * (R + R.T)


def nonaffine_response(atoms, strains, keep=None, solve=None, *, check=True):
    """The non-affine response ``u = -H^-1 Xi e`` of the discs ``keep`` to each strain ``e``.

    The one linear response of the package: the elastic constants, Newton's
    shear predictor and its cell step all take it from here.

    Parameters
    ----------
    atoms : ase.Atoms
        At a minimum (the formulas assume it), with a GranularCalculator.
    strains : array (3,) or (3, m)
        Strains ``e`` in Voigt form ``(xx, yy, 2 xy)``, one a column.
    keep : bool mask, optional
        The backbone (default: every disc).
    solve : callable, optional
        ``rhs (2 n_kept x m) -> (H^-1 rhs, solved)``, the columns without a
        solution left zero and ``solved`` False if there is one, for a
        caller with a factor of its own; default the
        pinned solve of the kept discs' Hessian
        (:func:`ase_granular.linalg.solve_translation_free`, with its
        stability check if ``check``).

    Returns
    -------
    LinearResponse
    """
    n = len(atoms)
    keep = np.ones(n, dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    strains = np.asarray(strains, dtype=float)
    columns = strains.reshape(3, -1)
    born, sigma, xi = affine_part(atoms, keep)
    area = abs(np.linalg.det(granular_calculator(atoms).pair_view(atoms).cell))
    n_kept = len(xi)
    rhs = -(xi.reshape(2 * n_kept, 3) @ columns)
    u, solved = np.zeros_like(rhs), False
    if n_kept > 1 and rhs.any():
        if solve is None:
            H = hessian_matrix(granular_calculator(atoms), atoms, ndim=2, discs=keep)
            u = solve_translation_free(H, rhs, best_connected(H), check_stable=check)
            solved = True
        else:
            u, solved = solve(rhs)
    return LinearResponse(born=born, sigma=sigma, xi=xi, u=u.reshape(n_kept, 2, columns.shape[1]),
                          keep=keep, area=float(area), solved=bool(solved))


def elastic_constants(atoms, *, remove_rattlers: bool = True, check: bool = True,
                      force_tolerance: float = FORCE_BALANCE_TOLERANCE) -> "ElasticConstants":
    """Elastic constants of the relaxed packing ``atoms``.

    Parameters
    ----------
    atoms : ase.Atoms
        With a GranularCalculator, in stable mechanical equilibrium (for
        example :class:`ase_granular.optimize.FIRE` to a small ``fmax``, or
        :func:`ase_granular.jamming.jam`): the formulas assume it.
    remove_rattlers : bool
        Remove the rattlers and their contacts.  False keeps every disc,
        which fails with :class:`UnstablePacking` if any disc rattles.
    check : bool
        Check that the backbone is in force balance (:class:`NotRelaxed`
        otherwise) and that its Hessian is positive definite
        (:class:`UnstablePacking` otherwise): ``docs/theory.md``, "Elastic constants".
        False skips both and returns whatever the formulas give.
    force_tolerance : float
        Largest residual force on a backbone disc, in units of the
        backbone's median contact force (:func:`force_balance`).

    Returns
    -------
    ElasticConstants
        Energy per area.  A packing whose discs are all rattlers (unjammed)
        has zero moduli.

    Raises
    ------
    NotRelaxed
        ``check`` and a residual force above ``force_tolerance``.
    UnstablePacking
        The backbone has zero modes beyond the translations, or (``check``)
        negative eigenvalues: a saddle.
    """
    granular_calculator(atoms)              # a TypeError naming the fix, if not ours
    n = len(atoms)
    network = contact_network(atoms)
    rattlers = network_rattlers(network) if remove_rattlers else np.zeros(n, dtype=bool)
    keep = ~rattlers
    if check:
        if not force_tolerance > 0.0:
            raise ValueError(f"force_tolerance must be positive, got {force_tolerance!r}")
        balance = force_balance(network, keep)
        if balance.ratio > force_tolerance:
            fmax = 0.1 * force_tolerance * balance.median_force
            raise NotRelaxed(
                f"the packing is not in mechanical equilibrium: the residual force on "
                f"backbone disc {balance.disc} is {balance.residual:.3e}, {balance.ratio:.3g} "
                f"times the median contact force {balance.median_force:.3e} (tolerance "
                f"force_tolerance={force_tolerance:g}), and the moduli assume equilibrium. "
                f"Relax the packing first, e.g. FIRE(atoms).run(fmax={fmax:.1e}) with "
                "ase_granular.optimize.FIRE, or pass check=False to compute them anyway")
    response = nonaffine_response(atoms, np.eye(3), keep, check=check)
    return ElasticConstants(born=response.born, relaxation=response.relaxation(),
                            sigma=response.sigma, area=response.area,
                            n_backbone=len(response.xi), rattlers=rattlers)

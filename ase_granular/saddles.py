"""Leaving a saddle that a minimiser stopped on (layer: workflows).

A minimiser stops where every force (and at fixed pressure the cell's
enthalpy gradient) is below its tolerance.  A saddle satisfies that too: near
jamming a mode can have a negative curvature of order ``p`` on a few
bucklers, or a cell direction can, and a relaxation whose residual has
almost no component along it converges before that direction has grown.
The certificate (:func:`ase_granular.certificate.certify`) sees it; these
functions move the packing off it, along the negative direction, far enough
that the minimiser's next run has a force above its tolerance to follow
(``docs/theory.md``, "Escaping a saddle of the enthalpy").

- :func:`unstable_discs`: the backbone Hessian itself has a negative pivot;
  :func:`escape_discs` moves the discs along a direction of negative
  curvature read off its factorisation (:func:`negative_direction`).
- a shear-unstable certificate: :func:`escape_cell` moves the cell along the
  certificate's negative direction and the discs along their non-affine
  response to it.

Each takes the sign of the lower enthalpy ``E + p A`` (both lower it at second
order; the third order picks) and an amplitude that doubles with ``attempt``.
"""
import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .analysis import cell_area, contact_network, mean_diameter, rattlers
from .calculator import granular_calculator
from .elasticity import nonaffine_response
from .extended import drop_low_parts
from .hessian import hessian_matrix
from .linalg import factorise, pinned

#: the force along the negative direction after an escape, in units of the tolerance
FORCE_MARGIN = 4.0


def unstable_discs(certificate):
    """True if the certificate's backbone Hessian has a negative pivot (a saddle in the
    discs' coordinates, whatever the cell)."""
    return certificate.backbone is not None and certificate.backbone.negative > 0


def negative_direction(atoms, keep):
    """A direction of negative curvature of the pinned backbone Hessian, and its curvature.

    From the factorisation ``P H P^T = L D L^T`` of the backbone Hessian
    (one disc pinned): for a negative pivot ``D_k``, ``x = P^T L^-T e_k`` has
    ``x^T H x = D_k < 0`` (one triangular solve).  Of the negative pivots the
    one of the lowest Rayleigh quotient ``D_k / |x|^2`` is taken.  Returns
    ``(u, curvature)``: ``u`` (N x 2, zero off the backbone and on the pinned
    disc) of unit norm, ``curvature`` its Rayleigh quotient; None if the
    factorisation has no negative pivot.
    """
    H = pinned(hessian_matrix(granular_calculator(atoms), atoms, ndim=2, discs=keep))
    factor = factorise(H)
    Lp, Li, Lx, D, q = factor.arrays
    negative = np.flatnonzero(D < 0)
    if factor.breakdown or len(negative) == 0:
        return None
    m = len(D)
    L = scipy.sparse.csc_matrix((Lx, Li, Lp), shape=(m, m)) + scipy.sparse.identity(m)
    upper = scipy.sparse.csr_matrix(L.T)
    best = None
    for k in negative:
        e = np.zeros(m)
        e[k] = 1.0
        y = scipy.sparse.linalg.spsolve_triangular(upper, e, lower=False)
        quotient = D[k] / float(y @ y)
        if best is None or quotient < best[0]:
            best = (quotient, y)
    quotient, y = best
    x = np.empty(m)
    x[q] = y                                  # back from the factorised order
    u = np.zeros((len(atoms), 2))
    u[keep] = x.reshape(-1, 2)
    return u / np.sqrt((u ** 2).sum()), float(quotient)


def escape_discs(atoms, pressure, fmax, overlap, attempt=0, keep=None):
    """Move the discs along a direction of negative curvature ``lambda`` of the backbone
    Hessian (:func:`negative_direction`): the largest disc displacement
    ``max(overlap, 4 fmax / (|lambda| v_max)) 2**attempt`` (``v_max`` the largest disc
    component of the unit direction), so that the force along it is above ``fmax``.
    ``keep``: the backbone (default: the non-rattlers)."""
    if keep is None:
        keep = ~rattlers(contact_network(atoms))
    found = negative_direction(atoms, keep)
    if found is None:
        raise ValueError("escape_discs: the backbone Hessian has no negative pivot to leave "
                         "along")
    v, curvature = found
    peak = float(np.sqrt((v ** 2).sum(axis=1)).max())
    amount = max(overlap, FORCE_MARGIN * fmax / (abs(curvature) * peak)) * 2.0 ** attempt
    u = v * (amount / peak)
    start = (atoms.positions.copy(), atoms.cell.array.copy())
    _lower_of_two(atoms, start, pressure, lambda sign: (np.zeros(3), sign * u))


def escape_cell(atoms, certificate, pressure, fmax, cell_factor, overlap, attempt=0):
    """Move ``atoms`` along the shear-unstable certificate's negative direction: the cell
    strain ``certificate.direction`` and the backbone's non-affine response to it, by the
    strain ``max(overlap / dbar, 4 fmax cell_factor / (A |lowest|)) 2**attempt`` (the
    cell's generalised force along it then above ``fmax``)."""
    direction = certificate.direction
    keep = ~certificate.rattlers
    response = nonaffine_response(atoms, direction, keep, check=False)
    u = np.zeros((len(atoms), 2))
    u[keep] = response.u[:, :, 0]
    area = cell_area(atoms)
    amount = max(overlap / mean_diameter(atoms),
                 FORCE_MARGIN * fmax * cell_factor / (area * abs(certificate.lowest)))
    amount *= 2.0 ** attempt
    start = (atoms.positions.copy(), atoms.cell.array.copy())
    _lower_of_two(atoms, start, pressure,
                  lambda sign: (sign * amount * direction, sign * amount * u))


def _lower_of_two(atoms, start, pressure, move):
    """Set ``atoms`` to ``start`` moved by ``move(+1)`` or ``move(-1)`` (each a strain and a
    displacement, :func:`strained`), whichever has the lower enthalpy ``E + p A``."""
    best = None
    for sign in (1.0, -1.0):
        strained(atoms, start, *move(sign))
        enthalpy = atoms.get_potential_energy() + pressure * cell_area(atoms)
        if best is None or enthalpy < best[0]:
            best = (enthalpy, sign)
    strained(atoms, start, *move(best[1]))


def strained(atoms, start, e, u):
    """Set ``atoms`` to the state ``start`` (positions, cell) deformed by ``I + e``
    (``e = (e_xx, e_yy, e_xy)``, the certificate's coordinates,
    ``I + e = [[1 + e_xx, 0], [e_xy, 1 + e_yy]]``) after displacing the discs by ``u``
    (N x 2) in the undeformed frame.  A move in double: the low parts of the positions
    and the cell, if any (``positions_lo``, ``cell_lo``), are dropped (the move is far
    larger than they are, and the relaxation that follows brings them back)."""
    drop_low_parts(atoms)
    positions, cell = start
    F = np.array([[1.0 + e[0], 0.0], [e[2], 1.0 + e[1]]])
    new_cell = cell.copy()
    new_cell[:2, :2] = cell[:2, :2] @ F
    new_positions = positions.copy()
    new_positions[:, :2] = (positions[:, :2] + u) @ F
    atoms.set_cell(new_cell, scale_atoms=False)
    atoms.positions = new_positions

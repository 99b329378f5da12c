"""Contact analysis of disc packings: contact network, rattlers, Z, phi, stresses.

Layer: analysis, on top of the calculator's pairs.  Every function here reads
the contacts from the attached calculator's neighbour list through its public
:meth:`~ase_granular.GranularCalculator.pair_view`, with the same contact
test as the energy (:mod:`ase_granular.contact`), so the contacts, the
rattlers and the moduli of a packing all come from one source
(:func:`ase_granular.calculator.granular_calculator` checks the calculator).

Conventions
-----------
- 2D quantities are per unit *area*: the 2D pressure is
  ``p = -(s_xx + s_yy) / 2 * Lz`` and the 2D shear stress ``tau = s_xy * Lz``,
  with ``s`` ASE's Voigt stress (energy per volume ``V = area * Lz``, negative
  under compression).  So ``p > 0`` for a compressed packing and ``tau > 0``
  when a positive simple shear (tilt increasing) stores energy.
- A contact is a pair of discs, or a disc and a periodic image of another,
  closer than the sum of their radii: overlap ``delta = r_i + r_j - d > 0``.
  Its repulsive normal force is ``k * delta**(alpha - 1)``.
- Rattlers follow the one rule of :func:`ase_granular.backbone.find_rattlers`
  (iteratively fewer than 3 contacts; why 3: ``docs/theory.md``, section
  "Elastic constants").
"""
from dataclasses import dataclass

import numpy as np

from .backbone import DIMENSION, find_rattlers
from .backbone import rattlers as pair_rattlers
from .calculator import GranularCalculator, granular_calculator
from .cell import planar_area, planar_cell, thickness
from .contact import force_array
from .kernels import contact_mask



# ------------------------------------------------------------------- basics
def disc_radii(atoms):
    """Radii of the discs: the calculator's ``radii`` if set (a number broadcast to
    every disc), else ``atoms.arrays['radius']``."""
    if isinstance(atoms.calc, GranularCalculator):
        return atoms.calc.disc_radii(atoms)
    if "radius" not in atoms.arrays:
        raise ValueError("no radii: set atoms.arrays['radius']")
    return np.asarray(atoms.arrays["radius"], dtype=float)


def mean_diameter(atoms):
    """Mean disc diameter (length)."""
    return 2.0 * float(disc_radii(atoms).mean())


def cell_area(atoms):
    """In-plane area of the cell ``|det(H)|`` (length**2), ``H`` the xy projection of
    ``a1, a2`` (:func:`ase_granular.cell.planar_cell`)."""
    H, volume = planar_cell(atoms.cell.array, atoms.pbc)
    return planar_area(H)


def packing_fraction(atoms):
    """Area fraction ``phi = sum(pi r_i**2) / area`` (overlaps not subtracted)."""
    return float(np.pi * np.sum(disc_radii(atoms) ** 2) / cell_area(atoms))


def pressure_from_stress(stress, lz):
    """2D pressure ``-(s_xx + s_yy) / 2 * |lz|`` (energy / area) from ASE Voigt stress;
    ``lz`` the cell's thickness ``V / A`` (:func:`ase_granular.cell.thickness`: ``Lz``
    for a planar cell)."""
    return float(-0.5 * (stress[0] + stress[1]) * abs(lz))


def shear_stress_from_stress(stress, lz):
    """2D shear stress ``s_xy * |lz|`` (energy / area) from ASE Voigt stress (``lz`` as
    :func:`pressure_from_stress`)."""
    return float(stress[5] * abs(lz))


def pure_shear_stress_from_stress(stress, lz):
    """2D pure-shear stress ``(s_xx - s_yy) / 2 * |lz|`` (energy / area) from ASE Voigt
    stress (``lz`` as :func:`pressure_from_stress`): the stress conjugate to pure shear
    along the axes, x extended."""
    return float(0.5 * (stress[0] - stress[1]) * abs(lz))


def pressure(atoms):
    """2D pressure of ``atoms`` from its calculator (energy / area, > 0 compressed)."""
    return pressure_from_stress(atoms.get_stress(), thickness(atoms.cell.array))


def shear_stress(atoms):
    """2D shear stress of ``atoms`` from its calculator (energy / area)."""
    return shear_stress_from_stress(atoms.get_stress(), thickness(atoms.cell.array))


def model_parameters(atoms):
    """``(k, alpha)`` of the attached GranularCalculator."""
    params = granular_calculator(atoms).parameters
    return float(params["k"]), float(params["alpha"])


# --------------------------------------------------------- contact network
@dataclass(frozen=True)
class ContactNetwork:
    """The contacts of a packing, one row per contact.

    ``i, j`` disc indices (``i <= j``); ``branch`` the vector (length) from the
    centre of ``i`` to the centre of the contacting image of ``j``;
    ``distance = |branch|``; ``overlap = r_i + r_j - distance > 0``;
    ``force`` the magnitude of the repulsive normal force ``k overlap**(alpha-1)``
    (energy / length), pushing ``j`` along ``branch`` and ``i`` against it.
    """

    n_discs: int
    i: np.ndarray
    j: np.ndarray
    branch: np.ndarray
    distance: np.ndarray
    overlap: np.ndarray
    force: np.ndarray

    def __len__(self):
        return len(self.i)

    def contacts_per_disc(self):
        """Number of contacts of each disc (a contact with a self-image counts twice)."""
        return (np.bincount(self.i, minlength=self.n_discs)
                + np.bincount(self.j, minlength=self.n_discs))

    def pairs(self):
        """The set of contacting pairs ``(i, j)``, for comparing networks.

        A pair is identified by its two discs only: two discs touch through at
        most one image whenever the cell is wider than two of the largest
        diameters, which holds for any packing of more than a few discs.
        """
        return set(zip(self.i.tolist(), self.j.tolist()))


def contact_network(atoms):
    """All contacts of ``atoms`` (see :class:`ContactNetwork`), from its calculator's list.

    Works for any tilt and for unwrapped positions; self-image contacts (a
    cell narrower than a diameter) are included once.  With positions in
    double-double (``positions_lo``) the contacts, branch vectors and overlaps
    are the view's own (:mod:`ase_granular.extended`).
    """
    pairs = granular_calculator(atoms).pair_view(atoms)
    touching = contact_mask(pairs)
    i_n, j_n = pairs.i_p[touching], pairs.j_p[touching]
    branch = pairs.branch_vectors()[touching]
    i, j = pairs.order_n[i_n].astype(np.int64), pairs.order_n[j_n].astype(np.int64)
    flip = i > j                       # each contact as (smaller, larger) user index
    i[flip], j[flip] = j[flip], i[flip]
    branch[flip] *= -1.0
    distance = np.sqrt(np.einsum("pc,pc->p", branch, branch))
    if len(pairs.overlap_p):         # positions in double-double: the view's own overlaps
        overlap = pairs.overlap_p[touching].copy()
    else:
        overlap = pairs.radius_n[i_n] + pairs.radius_n[j_n] - distance
    return ContactNetwork(n_discs=len(atoms), i=i, j=j, branch=branch, distance=distance,
                          overlap=overlap, force=force_array(overlap, pairs.k, pairs.alpha))


def contact_stress(network, atoms):
    """2D stress tensor (2x2, energy / area) from the contact forces.

    ``sigma = -(1/area) sum_c branch (x) f_c`` with ``f_c`` the force on ``j``,
    ASE's sign (negative under compression).  Equals the in-plane block of
    ``atoms.get_stress()`` times ``Lz``.
    """
    unit = network.branch / network.distance[:, None]
    virial = np.einsum("ca,cb->ab", network.branch, unit * network.force[:, None])
    return -virial / cell_area(atoms)


def contacts(atoms):
    """User indices ``(i, j)`` of the contacts (``delta > 0``), self-images included."""
    network = contact_network(atoms)
    return network.i, network.j


# ------------------------------------------------------------------ rattlers
def rattlers(network):
    """Rattler mask of a :class:`ContactNetwork` (:func:`ase_granular.backbone.find_rattlers`).

    Contacts of a disc with its own image (tiny cells only) move with the disc
    and cannot hold it, so they do not count.
    """
    other = network.i != network.j
    return find_rattlers(network.i[other], network.j[other], network.n_discs)


def rattler_mask(atoms):
    """Rattlers of ``atoms`` (boolean mask), by the one rule
    (:func:`ase_granular.backbone.find_rattlers`) on its calculator's contacts."""
    return pair_rattlers(granular_calculator(atoms).pair_view(atoms))


def coordination(network, rattler=None):
    """Mean contact number ``Z = 2 N_c / N``.

    With a rattler mask, only contacts between non-rattlers count and the
    average runs over non-rattlers (``Z = 2 N_c' / N'``; 0 if all rattle).
    """
    if rattler is None:
        return 2.0 * len(network) / network.n_discs
    n_stable = int(np.count_nonzero(~rattler))
    if n_stable == 0:
        return 0.0
    n_c = int(np.count_nonzero(~rattler[network.i] & ~rattler[network.j]))
    return 2.0 * n_c / n_stable


#: the cell's degrees of freedom a packing is stable against: its shape kept
#: (``"fixed"``) or relaxed at fixed pressure (``"free"``, every in-plane strain)
CELL_COUNTS = ("fixed", "free")


def isostatic_contacts(n_stable, cell="fixed", dimension=DIMENSION):
    """The fewest contacts of a stable periodic packing of ``n_stable`` non-rattlers.

    ``cell="fixed"``: ``N_iso = d (N' - 1) + 1``, the ``d (N' - 1)``
    translation-free coordinates and one more for a positive pressure
    (Goodrich, Liu and Nagel, PRL 109, 095704, 2012).  ``cell="free"``: the
    ``d (d + 1) / 2`` cell strains count as coordinates too, the pressure
    fixing the size, ``N_iso = d (N' - 1) + d (d + 1) / 2``: in 2D two more
    contacts, one for each shear (``docs/theory.md``, "Counting contacts").
    """
    if cell not in CELL_COUNTS:
        raise ValueError(f"cell must be one of {CELL_COUNTS}, got {cell!r}")
    if n_stable == 0:
        return 0
    extra = 1 if cell == "fixed" else dimension * (dimension + 1) // 2
    return dimension * (n_stable - 1) + extra


def isostatic_coordination(n_stable, dimension=DIMENSION):
    """Minimal Z of a jammed periodic packing of ``n_stable`` non-rattlers, cell shape fixed.

    ``2 N_iso / N'`` with ``N_iso`` of :func:`isostatic_contacts`, i.e.
    ``Z_iso = 2 d - 2 (d - 1) / N'``, which tends to ``Z_c = 2d``.
    """
    return 2.0 * isostatic_contacts(n_stable, "fixed", dimension) / n_stable


def bucklers(network, rattler=None):
    """Buckler mask: non-rattlers with exactly ``d + 1`` contacts among non-rattlers.

    A disc held by three contacts in 2D moves, to first order, almost
    perpendicular to its weakest one (Charbonneau, Corwin, Parisi and
    Zamponi, PRL 114, 125504, 2015).  Contacts with a disc's own image do not
    count, as for :func:`rattlers`.
    """
    rattler = rattlers(network) if rattler is None else np.asarray(rattler, dtype=bool)
    keep = (network.i != network.j) & ~rattler[network.i] & ~rattler[network.j]
    counts = np.bincount(network.i[keep], minlength=network.n_discs) + \
        np.bincount(network.j[keep], minlength=network.n_discs)
    return ~rattler & (counts == DIMENSION + 1)


def stable_contacts(network, rattler=None):
    """The number of contacts between non-rattlers (self-image contacts excluded)."""
    rattler = rattlers(network) if rattler is None else np.asarray(rattler, dtype=bool)
    keep = (network.i != network.j) & ~rattler[network.i] & ~rattler[network.j]
    return int(np.count_nonzero(keep))


def packing_summary(atoms, network=None):
    """One row describing a packing: a dict of floats/ints.

    Keys: ``phi``, ``pressure`` and ``shear_stress`` (2D, energy / area),
    ``energy`` (total), ``energy_per_disc``, ``n_contacts``, ``Z`` (all discs),
    ``Z_stable`` (rattlers removed), ``n_rattlers``, ``fmax`` (largest residual
    force).
    """
    if network is None:
        network = contact_network(atoms)
    rattler = rattlers(network)
    stress = atoms.get_stress()
    lz = thickness(atoms.cell.array)
    energy = float(atoms.get_potential_energy())
    forces = atoms.get_forces()
    return {
        "phi": packing_fraction(atoms),
        "pressure": pressure_from_stress(stress, lz),
        "shear_stress": shear_stress_from_stress(stress, lz),
        "energy": energy,
        "energy_per_disc": energy / len(atoms),
        "n_contacts": len(network),
        "Z": coordination(network),
        "Z_stable": coordination(network, rattler),
        "n_rattlers": int(np.count_nonzero(rattler)),
        "fmax": float(np.sqrt((forces ** 2).sum(axis=1).max())),
    }


# ------------------------------------------------------------------ scaling
def power_law_fit(x, y):
    """Least-squares fit of ``y = prefactor * x**exponent`` in log-log; returns ``(exponent, prefactor)``.

    Only points with ``x > 0`` and ``y > 0`` are used (at least two needed).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = (x > 0) & (y > 0)
    if np.count_nonzero(ok) < 2:
        raise ValueError("power_law_fit needs at least two positive points")
    exponent, log_prefactor = np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)
    return float(exponent), float(np.exp(log_prefactor))

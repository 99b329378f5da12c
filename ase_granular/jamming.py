"""Jammed packings at a target pressure: the O'Hern protocol (layer: workflows).

Protocol (O'Hern, Silbert, Liu and Nagel, PRE 68, 011306, 2003)
---------------------------------------------------------------
The cell shape is fixed; the packing fraction is changed by affine
compression or decompression (the in-plane cell and all positions scaled
together) and the energy is minimised after every change.  The minimised
pressure ``p(phi)`` vanishes below the jamming point ``phi_J`` and grows as
``(phi - phi_J)**(alpha - 1)`` above it, so the *reduced overlap*

    x(p) = (p dbar / k)**(1 / (alpha - 1)) / dbar       (dbar: mean diameter)

is close to linear in ``phi`` with a slope of order 1/2.  :func:`jam` finds the
``phi`` where ``p = p_target`` by secant steps on ``x(phi)``, safeguarded by
bisection between the last states below and above the target, and by
compression steps (doubling) while the packing is unjammed.  Each step
starts from the previous minimum, as in the compression/decompression
protocol.  A packing decompressed through its jamming point rearranges and
jams again elsewhere, so its earlier jammed states are then forgotten.

Tolerances (defaults)
---------------------
- residual force: every ``|F_i| < ftol * p_target * dbar`` with
  ``ftol = 1e-4`` (``p dbar`` is the typical contact force in 2D);
- pressure: ``|p / p_target - 1| < rtol = 1e-2``.

Pressures down to ~1e-7 (with ``k = 1``, diameters ~1) work in double
precision; :func:`jam` refuses a target whose force tolerance would fall below
the rounding floor of the forces (``100 eps L`` times the contact stiffness,
L the cell size).

Below that floor, ``precision="double-double"``
------------------------------------------------
The same protocol with the positions' low parts active
(``atoms.arrays["positions_lo"]``, :mod:`ase_granular.extended`): the
pressure, the forces and the certificate come from double-double overlaps,
and the packing reaches the target by continuation from one jammed in double
above the floor, each step refined by Newton in double-double
(:func:`ase_granular.deep.jam_extended`, :func:`ase_granular.optimize.refine.refine`),
at fixed shape or with the cell free.  The
force tolerance ``ftol * p * dbar`` can then lie far below the double floor
(``docs/theory.md``, "Newton in double-double").
"""
import numpy as np
from ase import Atoms

from .analysis import (cell_area, contact_network, isostatic_coordination, mean_diameter,
                       model_parameters, packing_fraction, packing_summary, power_law_fit,
                       pressure, rattlers)
from .contact import overlap_for_force, stiffness_array
from .interrupts import guarded
from .certificate import certify
from .saddles import escape_cell, escape_discs, unstable_discs
from .extended import deform, drop_low_parts
from .optimize import FIRE, fire_parameters, relax
from .optimize.cellstep import default_cell_factor
from .optimize.refine import largest_force

FORCE_TOLERANCE = 1e-4      # residual force / (p dbar)
PRESSURE_TOLERANCE = 1e-2   # relative
SLOPE_GUESS = 0.5           # d x / d phi, measured for bidisperse discs, both alphas
MAX_PHI_STEP = 0.05         # relative change of phi in one step
COMPRESSION_STEP = 0.01     # first relative compression of an unjammed packing
CELL_MODES = ("fixed", "free")   # jam's cell: shape kept, or relaxed at fixed pressure
PRECISIONS = ("double", "double-double")   # jam's positions: double, or with low parts


# ------------------------------------------------------------------ jamming
def set_packing_fraction(atoms, phi):
    """Scale the in-plane cell and the positions affinely to packing fraction ``phi``."""
    factor = np.sqrt(packing_fraction(atoms) / phi)
    if "positions_lo" in atoms.arrays:    # both parts of discs and cell, in double-double
        deform(atoms, (factor - 1.0) * np.eye(2))
        return
    cell = atoms.cell.array.copy()
    cell[:2, :2] *= factor
    atoms.set_cell(cell, scale_atoms=True)


def reduced_overlap(p, k, alpha, diameter):
    """``x = (p d / k)**(1/(alpha-1)) / d``: the overlap per diameter that gives pressure ``p``.

    In 2D the typical contact force at pressure ``p`` is ``p d``; ``x`` is
    the overlap of that force (:func:`ase_granular.contact.overlap_for_force`)
    per diameter.
    """
    return overlap_for_force(p * diameter, k, alpha) / diameter


@guarded
def jam(atoms: Atoms, target_pressure: float, *, ftol: float = FORCE_TOLERANCE,
        rtol: float = PRESSURE_TOLERANCE, optimizer=None, optimizer_kwargs=None,
        max_iterations: int = 60, steps: int = 1_000_000, cell: str = "fixed",
        precision: str = "double") -> dict:
    """Bring ``atoms`` to a jammed state at the 2D pressure ``target_pressure``.

    Compresses or decompresses affinely at fixed cell shape and minimises the
    energy after each step (see the module docstring for the protocol and the
    tolerances).  With ``cell="free"`` the fixed-shape result is then relaxed
    at the fixed 2D pressure ``target_pressure`` with every in-plane cell
    strain free (:class:`ase_granular.optimize.FIRE` with
    ``pressure=target_pressure, cell_mask=(True, True, True)``, its time
    steps from :func:`~ase_granular.optimize.fire_parameters`), to the same
    force tolerance: the residual shear stress vanishes and the normal
    stresses equal ``-target_pressure``, to within ``fmax * sqrt(N) / A``
    (FIRE's cell tolerance, ``N`` discs, ``A`` the area).

    Parameters
    ----------
    atoms : ase.Atoms
        With a GranularCalculator attached; changed in place.
    target_pressure : float
        2D pressure, energy per area, positive.
    ftol : float
        Residual force tolerance in units of ``target_pressure * dbar``
        (``dbar`` the mean diameter).
    rtol : float
        Relative tolerance of the pressure.
    optimizer, optimizer_kwargs
        As in :func:`ase_granular.optimize.relax` (default: the compiled FIRE).
    max_iterations : int
        Most minimisations.
    steps : int
        Most optimiser steps per minimisation.
    cell : {"fixed", "free"}
        ``"fixed"`` (default): the cell shape is kept (the O'Hern protocol);
        ``"free"``: then relaxed at fixed pressure, cell shape free, as above.
    precision : {"double", "double-double"}
        ``"double"`` (default): positions in double, targets above the rounding
        floor (:func:`smallest_resolvable_pressure`); ``"double-double"``: the
        positions carry low parts (``atoms.arrays["positions_lo"]``, created;
        with ``cell="free"`` the cell too, ``atoms.info["cell_lo"]``), for
        targets far below that floor
        (:func:`ase_granular.deep.jam_extended`).  ``optimizer`` then drives
        the double stages only.  With ``"double"`` any low parts are dropped
        first (the optimisers move the positions in double).

    Returns
    -------
    dict
        :func:`~ase_granular.analysis.packing_summary` plus
        ``target_pressure``, ``iterations``, ``steps`` (optimiser steps),
        ``fmax_tolerance``, ``rattlers`` (mask), ``cell`` (the mode),
        ``precision``, ``max_force`` (the largest residual force reached) and
        ``certificate``, the verdict of
        :func:`ase_granular.certificate.certify` at ``target_pressure``
        (``"jammed"``, ``"shear-unstable"`` or ``"not jammed"``), and ``escapes``
        (with ``cell="free"``, the saddles of the enthalpy :func:`relax_cell`
        left along the certificate's negative direction; 0 otherwise).  On success
        every residual force is below ``ftol * target_pressure * dbar`` and the
        pressure is within ``rtol`` of the target; RuntimeError after
        ``max_iterations`` minimisations, or if the free-cell relaxation does
        not converge in ``steps``.
    """
    check_cell_mode(cell)
    check_target_pressure(target_pressure)
    check_precision(precision)
    k, alpha = model_parameters(atoms)
    diameter = mean_diameter(atoms)
    fmax = ftol * target_pressure * diameter
    if precision == "double-double":
        from .deep import jam_extended     # the workflow on top of this one
        return jam_extended(atoms, target_pressure, ftol=ftol, rtol=rtol, optimizer=optimizer,
                            optimizer_kwargs=optimizer_kwargs, steps=steps, cell=cell)
    _check_resolvable(atoms, target_pressure, ftol)
    drop_low_parts(atoms)

    def relax_to(tolerance):
        return relax(atoms, tolerance, optimizer=optimizer, optimizer_kwargs=optimizer_kwargs,
                     steps=steps)
    target_x = reduced_overlap(target_pressure, k, alpha, diameter)

    jammed = []                     # (phi, x) of jammed states of the current packing
    below = above = None            # latest phi under / over the target
    compression = COMPRESSION_STEP  # relative step while unjammed
    previous_phi = None
    total_steps = escapes = 0
    for iteration in range(1, max_iterations + 1):
        total_steps += relax_to(fmax)
        p = pressure(atoms)
        phi = packing_fraction(atoms)
        if abs(p / target_pressure - 1.0) <= rtol:
            settled = settle(atoms, target_pressure, fmax, relax_to, cell_free=False,
                             converged=True)
            total_steps += settled["steps"]
            escapes += settled["escapes"]
            certificate = settled["certificate"]
            if settled["escapes"] and abs(pressure(atoms) / target_pressure - 1.0) > rtol:
                continue          # the minimum it found is off the target: on with the search
            if cell == "free":
                relaxed = relax_cell(atoms, target_pressure, fmax, steps)
                total_steps += relaxed["steps"]
                escapes += relaxed["escapes"]
                certificate = relaxed["certificate"]
            network = contact_network(atoms)
            result = packing_summary(atoms, network)
            result.update(target_pressure=target_pressure, iterations=iteration,
                          steps=total_steps, fmax_tolerance=fmax, rattlers=rattlers(network),
                          cell=cell, certificate=certificate.verdict, escapes=escapes,
                          precision=precision, max_force=largest_force(atoms.get_forces()))
            return result
        if p < target_pressure:
            below = phi
        else:
            above = phi
        if p >= 0.1 * target_pressure:
            jammed.append((phi, reduced_overlap(p, k, alpha, diameter)))
            new_phi = _secant(jammed, target_x)
        else:
            if jammed:
                # decompressed through phi_J: the discs rearrange and jam anew at
                # another phi, so the old jammed states (and bound) no longer apply
                compression = 0.5 * abs(phi / previous_phi - 1.0)
                jammed, above = [], None
            new_phi = phi * (1.0 + compression)
            compression = min(2.0 * compression, MAX_PHI_STEP)
        if below is not None and above is not None and above - below < 1e-12 * phi:
            below = above = None  # p(phi) jumps over the target here: leave the bracket
        new_phi = _safeguard(new_phi, phi, below, above)
        previous_phi = phi
        set_packing_fraction(atoms, new_phi)
    raise RuntimeError(f"jam: pressure {p:.4g} not within {rtol} of {target_pressure:.4g} "
                       f"after {max_iterations} minimisations")


#: most escapes from saddles (:mod:`ase_granular.saddles`) in one jam or one relax_cell
MAX_ESCAPES = 8


def relax_cell(atoms, pressure, fmax, steps=1_000_000, max_escapes=MAX_ESCAPES):
    """Relax discs and every in-plane cell strain at the fixed 2D ``pressure`` to ``fmax``,
    to a state the certificate does not find unstable.

    The package FIRE at fixed pressure (``cell_mask=(True, True, True)``), its
    time steps from the contacts, then :func:`settle`: certified, and moved
    off a saddle of the enthalpy where it stopped on one.

    Returns :func:`settle`'s dict: ``steps`` (FIRE steps in all), ``escapes``,
    ``fmax`` (the tolerance reached) and ``certificate``.  RuntimeError if FIRE
    does not converge in ``steps``, or if the state is still unstable after
    ``max_escapes`` escapes.
    """
    if not 0.0 < pressure < np.inf:
        raise ValueError(f"a free-cell relaxation needs a positive, finite pressure, "
                         f"got {pressure}")

    def fire(tolerance):
        opt = FIRE(atoms, logfile=None, pressure=pressure, cell_mask=(True, True, True),
                   **fire_parameters(atoms))
        if not opt.run(fmax=tolerance, steps=steps):
            raise RuntimeError(f"jam(cell='free'): FIRE at fixed pressure {pressure:.4g} did "
                               f"not reach fmax={tolerance:.3g} in {steps} steps")
        return int(opt.nsteps)

    return settle(atoms, pressure, fmax, fire, cell_free=True, max_escapes=max_escapes)


def settle(atoms, pressure, fmax, relax_to, *, cell_free, converged=False,
           max_escapes=MAX_ESCAPES):
    """Relax with ``relax_to(tolerance)`` (returns its steps) until the certificate finds no
    saddle: a state whose backbone Hessian has a negative eigenvalue, or with
    ``cell_free`` a shear-unstable one (``docs/theory.md``, "Escaping a saddle of
    the enthalpy").

    A minimiser stops where every force is below its tolerance, which a saddle
    satisfies too, and so may a state that is not yet close enough to its
    minimum for the minimum's Hessian (a relaxation to ``fmax`` leaves the
    discs about ``fmax / k_min`` from it, which near jamming can be a fair
    fraction of an overlap).  So on the first unstable verdict the state is
    relaxed further, to ``fmax / 100`` (not below ten times the rounding floor
    of the forces, :func:`force_floor`), and certified again; a state still
    unstable is moved off the saddle along its negative direction
    (:mod:`ase_granular.saddles`) and relaxed again, at most ``max_escapes``
    times.  ``converged``: the state is already relaxed to ``fmax`` (else it is
    relaxed first).

    Returns a dict: ``steps``, ``escapes``, ``fmax`` (the tolerance of the last
    relaxation) and ``certificate``.
    """
    k, alpha = model_parameters(atoms)
    diameter = mean_diameter(atoms)
    overlap = reduced_overlap(pressure, k, alpha, diameter) * diameter
    floor = 10.0 * force_floor(atoms, pressure)
    tolerance, tightened = fmax, False
    steps = 0 if converged else relax_to(tolerance)
    escapes = 0
    while True:
        certificate = certify(atoms, pressure)
        discs = unstable_discs(certificate)
        cell = cell_free and certificate.verdict == "shear-unstable"
        if not discs and not cell:
            return {"steps": steps, "escapes": escapes, "fmax": tolerance,
                    "certificate": certificate}
        if not tightened and tolerance > floor:
            tolerance, tightened = max(tolerance / 100.0, floor), True
        elif escapes == max_escapes:
            raise RuntimeError(f"still {certificate.verdict} at pressure {pressure:.4g} after "
                               f"{max_escapes} escapes from saddles (relaxed to "
                               f"fmax={tolerance:.3g})")
        elif discs:
            escape_discs(atoms, pressure, tolerance, overlap, escapes)
            escapes += 1
        else:
            escape_cell(atoms, certificate, pressure, tolerance,
                        default_cell_factor(len(atoms)), overlap, escapes)
            escapes += 1
        steps += relax_to(tolerance)


def pressure_series(atoms, pressures, **jam_kwargs):
    """Jam ``atoms`` at each pressure in increasing order; the list of :func:`jam` results.

    The first, lowest pressure jams the initial state (best a random one below
    jamming) just above its jamming point; each next one compresses the
    previous packing, as O'Hern et al. measured the scaling above phi_J.
    (Going the other way, decompressing from p ~ 0.1, anneals the packing
    and ends at a phi_J higher by ~0.005.)
    """
    return [jam(atoms, p, **jam_kwargs) for p in sorted(pressures)]


def jamming_scaling(series, fit_range=(1e-5, 1e-2), dz_fit_range=(1e-4, 1e-1)):
    """Jamming point and scaling exponents from several pressure series.

    ``series``: one list of :func:`jam` results per packing (as from
    :func:`pressure_series`).  ``phi_J`` of a packing is its ``phi`` at the
    lowest pressure, where the energy has just become non-zero (the
    criterion of O'Hern et al.; with ``p_min = 1e-7`` and ``k = 1`` the bias
    is ``~p_min**(1/(alpha-1))``, 1e-7 harmonic, 1e-5 Hertzian).  The excess
    contact number is ``dZ = Z_stable - Z_iso(N')`` (see
    :func:`~ase_granular.analysis.isostatic_coordination`), which tends to
    ``Z - 4``.  Power laws in ``dphi = phi - phi_J`` are fitted in log-log
    to all packings pooled, over the target pressures within ``fit_range`` for the
    pressure and the energy, ``dz_fit_range`` for ``dZ``: the square root
    holds only with many excess contacts, ``N**2 dphi >> 1`` (Goodrich, Liu
    and Nagel, PRL 109, 095704, 2012), which for N ~ 256 starts near p = 1e-4.

    Returns ``{"phi_J": array, "rows": [dict], "fits": {"pressure": (exponent,
    prefactor), "energy_per_disc": ..., "dZ": ...}, "fit_ranges": {same keys:
    (p_lo, p_hi)}}``; rows hold ``packing``, ``dphi``, ``dZ`` and the jam
    results' scalars.
    """
    phi_J = np.array([min(s, key=lambda r: r["pressure"])["phi"] for s in series])
    rows = []
    for n, (results, phi_j) in enumerate(zip(series, phi_J)):
        for r in results:
            row = {key: value for key, value in r.items() if np.isscalar(value)}
            n_stable = len(r["rattlers"]) - r["n_rattlers"]
            row.update(packing=n, dphi=r["phi"] - phi_j,
                       dZ=r["Z_stable"] - isostatic_coordination(n_stable))
            rows.append(row)
    windows = {"pressure": tuple(fit_range), "energy_per_disc": tuple(fit_range),
               "dZ": tuple(dz_fit_range)}
    fits = {key: _fit(rows, key, window) for key, window in windows.items()}
    return {"phi_J": phi_J, "rows": rows, "fits": fits, "fit_ranges": windows}


def _fit(rows, key, window):
    lo, hi = window[0] * (1 - 1e-9), window[1] * (1 + 1e-9)  # geomspace rounding
    inside = [r for r in rows if lo <= r["target_pressure"] <= hi]
    return power_law_fit([r["dphi"] for r in inside], [r[key] for r in inside])


def _secant(jammed, target_x):
    """Next phi from the last two jammed states (one: the slope guess)."""
    phi2, x2 = jammed[-1]
    slope = SLOPE_GUESS
    if len(jammed) >= 2:
        phi1, x1 = jammed[-2]
        if phi2 != phi1 and (x2 - x1) / (phi2 - phi1) > 0.0:
            slope = (x2 - x1) / (phi2 - phi1)
    return phi2 + (target_x - x2) / slope


def _safeguard(new_phi, phi, below, above):
    """Keep a proposal inside the bracket (else bisect) and within MAX_PHI_STEP."""
    if below is not None and above is not None and below < above:
        if not below < new_phi < above:
            new_phi = 0.5 * (below + above)
    return float(np.clip(new_phi, phi * (1.0 - MAX_PHI_STEP), phi * (1.0 + MAX_PHI_STEP)))


def check_cell_mode(cell):
    """Refuse a ``cell`` that :func:`jam` refuses (not one of :data:`CELL_MODES`), before any
    work."""
    if not isinstance(cell, str) or cell not in CELL_MODES:
        raise ValueError(f"cell must be 'fixed' or 'free', got {cell!r}")


def check_precision(precision):
    """Refuse a ``precision`` :func:`jam` refuses (not one of :data:`PRECISIONS`), before
    any work."""
    if not isinstance(precision, str) or precision not in PRECISIONS:
        raise ValueError(f"precision must be 'double' or 'double-double', got {precision!r}")


def check_target_pressure(target_pressure):
    """Refuse a target pressure :func:`jam` refuses on its face (not positive and finite),
    before any work; the floor of double precision needs the packing
    (:func:`smallest_resolvable_pressure`)."""
    if not 0.0 < target_pressure < np.inf:
        raise ValueError(f"target_pressure must be positive and finite, got {target_pressure}")


def _unresolvable(atoms, pressure, ftol):
    """Why ``pressure`` (with ``ftol``) is below the rounding floor of ``atoms``, or ''.

    The floors: of the positions for the overlap (``100 eps sqrt(A)``), and of
    the forces for the force tolerance ``ftol p d`` (that resolution times the
    contact stiffness at the overlap).
    """
    k, alpha = model_parameters(atoms)
    diameter = mean_diameter(atoms)
    resolution = position_resolution(atoms)
    overlap = reduced_overlap(pressure, k, alpha, diameter) * diameter
    if not overlap > resolution:
        return (f"the contact overlap at this pressure, {overlap:.3g} (alpha = {alpha:g}), is "
                f"below the double-precision resolution {resolution:.3g} of the positions")
    floor = force_floor(atoms, pressure)
    fmax = ftol * pressure * diameter
    if fmax < floor:
        return (f"the force tolerance {fmax:.3g} (ftol {ftol:g} times p d) is below the "
                f"double-precision floor {floor:.3g} of this packing")
    return ""


def position_resolution(atoms):
    """``100 eps sqrt(A)``: how finely double precision resolves a position in the cell."""
    return 100.0 * np.finfo(float).eps * np.sqrt(cell_area(atoms))


def force_floor(atoms, pressure):
    """The rounding floor of the forces at ``pressure``: :func:`position_resolution` times
    the contact stiffness at the typical overlap ``x(p) dbar``."""
    k, alpha = model_parameters(atoms)
    diameter = mean_diameter(atoms)
    overlap = reduced_overlap(pressure, k, alpha, diameter) * diameter
    return position_resolution(atoms) * float(stiffness_array(overlap, k, alpha))


def smallest_resolvable_pressure(atoms, ftol=FORCE_TOLERANCE):
    """The lowest target pressure :func:`jam` accepts for ``atoms`` at ``ftol`` (to 1 %).

    Both floors fall with the pressure faster than the tolerance does, so the
    accepted pressures are those above this one.
    """
    low, high = 1e-300, 1e300
    while high / low > 1.01:
        middle = np.sqrt(low) * np.sqrt(high)
        if _unresolvable(atoms, middle, ftol):
            low = middle
        else:
            high = middle
    return float(high)


def _check_resolvable(atoms, pressure, ftol):
    """Refuse a target below the rounding floor, naming the lowest pressure that is not."""
    why = _unresolvable(atoms, pressure, ftol)
    if why:
        lowest = smallest_resolvable_pressure(atoms, ftol)
        raise ValueError(f"{why}: raise the target pressure to at least {lowest:.2g} (or "
                         f"jam's ftol, or alpha)")

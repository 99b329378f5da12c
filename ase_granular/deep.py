"""Jammed packings below the double-precision floor: :func:`jam_extended` (layer: workflows).

:func:`ase_granular.jam` with ``precision="double-double"`` comes here.  The
positions carry low parts (``atoms.arrays["positions_lo"]``), and with the
cell free the cell too (``atoms.info["cell_lo"]``): the pressure, the forces,
the stress and the certificate then come from double-double overlaps
(:mod:`ase_granular.extended`), and the packing reaches a target far below
the floor of double precision by continuation from one jammed in double above
it, every step refined by Newton in double-double
(:func:`ase_granular.optimize.refine.refine`; the derivation and the
convergence argument are in ``docs/theory.md``, "Newton in double-double").

At fixed shape (``cell="fixed"``, the O'Hern protocol) each step of the
pressure is an affine compression of discs and cell in double-double plus the
backbone's linear non-affine response, then a refinement of the discs.  With
the cell free (``cell="free"``, the shear-stabilised protocol of Dagois-Bohy
et al.) the refinement itself moves the cell at the step's pressure: its
first Newton step of the cell is the prediction, and a step counts only when
the certificate, cell free, says jammed.
"""
import numpy as np

from .analysis import (contact_network, mean_diameter, model_parameters, packing_fraction,
                       packing_summary, pressure, rattlers)
from .certificate import certify
from .elasticity import nonaffine_response
from .extended import add_displacement, drop_low_parts, restore, snapshot
from .jamming import (FORCE_TOLERANCE, PRESSURE_TOLERANCE, SLOPE_GUESS, _unresolvable,
                      check_target_pressure, force_floor, jam, reduced_overlap, relax_cell,
                      set_packing_fraction, smallest_resolvable_pressure)
from .optimize import relax
from .optimize.refine import largest_force, refine

#: the double jam's pressure over the lowest resolvable one: at most START_FACTOR, and the
#: packing's own pressure where that is lower but above START_MIN_FACTOR (a packing jammed
#: just above the floor, a ladder of pressures, starts where it stands).  FIRE in double
#: slows down near jamming, most with the cell free: at 10 times the floor FIRE at fixed
#: pressure ran past a million steps (N = 256), and at N = 4096 the fixed-shape jam from a
#: random state ran 50 minutes, or failed to leave a saddle; from 300 times the floor the
#: continuation down costs little (N = 1024 at p = 1e-12: 4.3 s against 5.1 s from 10
#: times; N = 4096: 72 s).  But decompression at a fixed network scales every force with
#: p, so a packing keeps the excess contacts it had where the continuation started
START_FACTOR = 300.0
START_MIN_FACTOR = 10.0
#: the continuation's relative steps of the pressure (first, largest, smallest), most steps
FIRST_STEP = 0.05
MAX_STEP = 0.5
MIN_STEP = 1e-4
MAX_CONTINUATION = 5000
#: where a continuation step fails above the double floor, FIRE in double first relaxes to
#: this fraction of :func:`~ase_granular.jamming.force_floor` (a few eps L times the
#: stiffness); below the floor, FIRE in double-double to this fraction of ``p dbar``
DOUBLE_STOP = 0.05
FIRE_STOP = 1e-3


def jam_extended(atoms, target_pressure, *, ftol=FORCE_TOLERANCE, rtol=PRESSURE_TOLERANCE,
                 optimizer=None, optimizer_kwargs=None, steps=1_000_000, cell="fixed",
                 max_continuation=MAX_CONTINUATION):
    """:func:`~ase_granular.jam` with ``precision="double-double"``: a jammed packing at a
    target pressure below the double-precision floor, by continuation from one above it.

    1. For a packing that carries low parts already and refines where it stands
       (a previous result: a ladder of pressures), that state.  Otherwise
       :func:`~ase_granular.jam` in double (its default ``ftol``, the same
       ``cell``) at ``p0 = max(target, START_FACTOR *``
       :func:`~ase_granular.jamming.smallest_resolvable_pressure` ``)``, or at the
       packing's own pressure where that is lower but above ``START_MIN_FACTOR``
       times the floor (a ladder: it starts where it stands), FIRE in double on to
       ``DOUBLE_STOP`` times :func:`~ase_granular.jamming.force_floor`, then
       :func:`~ase_granular.optimize.refine.refine` with the low parts active
       to ``ftol p0 dbar`` (with the cell free, at the pressure ``p0``).
    2. Steps of the pressure towards the target, each a relative change of at most
       ``step`` (from ``FIRST_STEP``, grown by half after a success up to
       ``MAX_STEP``, quartered after a failure, the state restored).  At fixed
       shape: the packing fraction for the goal from the measured ``dx/dphi``
       (:func:`~ase_granular.jamming.reduced_overlap`), the affine compression in
       double-double (:func:`~ase_granular.jamming.set_packing_fraction`) plus
       the linear non-affine response of the backbone
       (:func:`ase_granular.elasticity.nonaffine_response`), then
       :func:`~ase_granular.optimize.refine.refine` to ``ftol`` times the goal's
       ``p dbar``.  Without the predictor the affine step alone opens contacts
       by the dozen once it exceeds a few per cent of the overlaps: the
       non-affine displacements near jamming are tens of times the strain.
       With the cell free: ``refine(..., pressure=goal)``, whose first cell step
       is the prediction, and the step counts only if the certificate (cell
       free) then says jammed.
    3. At the target, :func:`~ase_granular.certificate.certify` (on the
       double-double contacts).

    Where a refinement fails (a rearrangement: the packing loses its backbone
    on the way, which a Newton refinement cannot follow; or a contact at the
    edge of opening, where Newton's matrix jumps from step to step), FIRE at
    fixed cell relaxes the state first and the refinement starts again from
    there: above the double floor in double (``optimizer``, the compiled FIRE
    by default), to ``DOUBLE_STOP`` times the force floor, with the cell free
    after :func:`~ase_granular.jamming.relax_cell` (FIRE at fixed pressure, in
    double: the cell's relaxation can open a contact); below it the package
    FIRE with the positions in double-double, to ``FIRE_STOP p dbar`` (at
    fixed cell: FIRE at fixed pressure in double-double is not built).  If
    that FIRE does not converge, or the refinement still fails, the state is
    restored and the step quartered.  RuntimeError if the step falls below
    ``MIN_STEP``, or after ``max_continuation`` steps.  Returns
    :func:`~ase_granular.jam`'s dict (``iterations``: continuation steps,
    ``steps``: the double jam's optimiser steps, the FIRE steps and the Newton
    iterations, ``factorisations``, ``fire_runs``: the failed refinements FIRE
    relaxed, ``cell_steps``: the refinements' cell steps).
    """
    check_target_pressure(target_pressure)
    free = cell == "free"
    k, alpha = model_parameters(atoms)
    diameter = mean_diameter(atoms)
    fmax = ftol * target_pressure * diameter
    counts = {"steps": 0, "factorisations": 0, "cell_steps": 0, "fire_runs": 0}

    def refined_at(goal):
        result = refine(atoms, ftol * goal * diameter, pressure=goal if free else None)
        counts["steps"] += result.iterations
        counts["factorisations"] += result.factorisations
        counts["cell_steps"] += result.cell_steps
        if not result.converged:
            return False
        if free:
            counts["factorisations"] += 1
            return certify(atoms, goal).verdict == "jammed"
        return True

    def refined_after_fire(goal):
        # a rearrangement (or a contact at the edge of opening, where Newton's matrix
        # jumps): FIRE relaxes the state first, then the refinement
        counts["fire_runs"] += 1
        try:
            relaxed_by_fire(goal)
        except RuntimeError:        # FIRE did not converge: the step has failed
            if "positions_lo" not in atoms.arrays:
                atoms.arrays["positions_lo"] = np.zeros((len(atoms), 3))
            return False
        return refined_at(goal)

    def relaxed_by_fire(goal):
        if _unresolvable(atoms, goal, FORCE_TOLERANCE):
            # below the floor: the package FIRE, in double-double (the low parts kept)
            counts["steps"] += relax(atoms, max(ftol, FIRE_STOP) * goal * diameter,
                                     steps=steps)
        else:
            # above it: in double (dropping the low parts), with the cell free first FIRE at
            # fixed pressure (a contact the cell's relaxation opens: the network changes
            # with the cell), then FIRE at fixed cell (any optimiser; compiled by default)
            cell_lo = None if free else atoms.info.get("cell_lo")
            drop_low_parts(atoms)
            if free:
                counts["steps"] += relax_cell(atoms, goal, FORCE_TOLERANCE * goal * diameter,
                                              steps)["steps"]
            counts["steps"] += relax(atoms, max(ftol * goal * diameter,
                                                DOUBLE_STOP * force_floor(atoms, goal)),
                                     optimizer=optimizer, optimizer_kwargs=optimizer_kwargs,
                                     steps=steps)
            atoms.arrays["positions_lo"] = np.zeros((len(atoms), 3))
            if cell_lo is not None:
                atoms.info["cell_lo"] = cell_lo

    escapes = 0
    if _continued(atoms, refined_at):      # low parts, refined where it stands
        start = pressure(atoms)
    else:
        floor = smallest_resolvable_pressure(atoms)
        start = max(target_pressure, min(START_FACTOR * floor,
                                         max(START_MIN_FACTOR * floor, pressure(atoms))))
        first = jam(atoms, start, rtol=rtol, optimizer=optimizer,
                    optimizer_kwargs=optimizer_kwargs, steps=steps, cell=cell)
        escapes = first["escapes"]
        counts["steps"] += first["steps"] + relax(
            atoms, DOUBLE_STOP * force_floor(atoms, start), optimizer=optimizer,
            optimizer_kwargs=optimizer_kwargs, steps=steps)  # to the floor of the double forces
        atoms.arrays["positions_lo"] = np.zeros((len(atoms), 3))
        if not (refined_at(start) or refined_after_fire(start)):
            raise RuntimeError(f"jam: the double-double refinement of the packing jammed at "
                               f"{start:.3g} stopped, or is not jammed there")
    p, phi = pressure(atoms), packing_fraction(atoms)
    slope, step, iteration = SLOPE_GUESS, FIRST_STEP, 0
    while abs(p / target_pressure - 1.0) > rtol:
        iteration += 1
        if iteration > max_continuation:
            raise RuntimeError(f"jam: pressure {p:.4g} after {max_continuation} continuation "
                               f"steps towards {target_pressure:.4g}")
        goal = max(target_pressure, p * (1.0 - step)) if p > target_pressure else \
            min(target_pressure, p * (1.0 + step))
        x, x_goal = (reduced_overlap(q, k, alpha, diameter) for q in (p, goal))
        saved = snapshot(atoms)
        if not free:
            counts["factorisations"] += _predicted_compression(atoms, phi + (x_goal - x) / slope)
        if refined_at(goal):
            p_new, phi_new = pressure(atoms), packing_fraction(atoms)
            x_new = reduced_overlap(p_new, k, alpha, diameter)
            if phi_new != phi and (x_new - x) / (phi_new - phi) > 0.0:
                slope = (x_new - x) / (phi_new - phi)
            p, phi = p_new, phi_new
            step = min(1.5 * step, MAX_STEP)
            continue
        if refined_after_fire(goal):
            p, phi = pressure(atoms), packing_fraction(atoms)
            continue
        restore(atoms, saved)
        step *= 0.25
        if step < MIN_STEP:
            raise RuntimeError(
                f"jam: at pressure {p:.4g} no step of the pressure by {MIN_STEP:g} or more "
                "refines to a jammed packing, with or without FIRE first")
    certificate = certify(atoms, target_pressure)
    network = contact_network(atoms)
    result = packing_summary(atoms, network)
    result.update(target_pressure=target_pressure, iterations=iteration,
                  fmax_tolerance=fmax, rattlers=rattlers(network), cell=cell,
                  certificate=certificate.verdict, escapes=escapes,
                  precision="double-double", max_force=largest_force(atoms.get_forces()),
                  start_pressure=start, **counts)
    return result


def _continued(atoms, refined_at):
    """Whether a packing that already carries low parts refines where it stands (at its
    own pressure, ``refined_at``); if not, its low parts are dropped, for
    :func:`jam_extended` to start from a double jam."""
    if "positions_lo" in atoms.arrays:
        p = pressure(atoms)
        if p > 0.0 and refined_at(p):
            return True
    drop_low_parts(atoms)
    return False


def _predicted_compression(atoms, phi):
    """Take a minimum to packing fraction ``phi``: the affine part in double-double and the
    backbone's linear non-affine response; returns the factorisations (one)."""
    keep = ~rattlers(contact_network(atoms))
    factor = np.sqrt(packing_fraction(atoms) / phi)
    response = nonaffine_response(atoms, np.array([factor - 1.0, factor - 1.0, 0.0]), keep,
                                  check=False)
    set_packing_fraction(atoms, phi)
    u = np.zeros((len(atoms), 2))
    u[keep] = response.u[:, :, 0]
    add_displacement(atoms, u)
    return 1

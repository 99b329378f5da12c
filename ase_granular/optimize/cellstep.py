r"""The cell's step at fixed pressure on the relaxed enthalpy: Newton's, as pure functions.

At a fixed-cell minimum the enthalpy ``E + p A`` is a function of the strain
alone.  The cell moves by the deformation ``M = [[1 + e_xx, 0], [e_xy, 1 +
e_yy]]`` (rows convention: ``cell <- cell M``, the discs affinely with it and
their non-affine response; ``a1`` stays along x), and ``e = -C_ff^-1 (s + p
I)_f`` on the free strains, with ``C`` the relaxed elastic constants
(:func:`ase_granular.elasticity.nonaffine_response`); capped at
``max_strain_step``, and so that the predicted change of the stress is at
most half the larger of the target and the present pressure (near jamming the
pressure is far from linear in the strain: a full step could unjam the
packing).  Without a stable stiffness the cell is compressed or dilated
evenly by a growing strain, as ``jam`` does below phi_J.  Derivation:
``docs/theory.md``, "Fixed pressure: the cell step".
"""
import numpy as np


def cell_force(stress, area, pressure, cell_mask, cell_factor):
    """The generalised force on the cell, as the package FIRE's, and its largest row.

    ``stress`` the 2D stress in Voigt form ``[xx, yy, xy]`` (energy per area,
    ASE sign), ``area`` the cell's.  ``g = -A (s + p I) / cell_factor`` on
    the free strains ``(xx, yy, xy)`` (rows ``(g_xx, 0)`` and ``(g_xy,
    g_yy)``: minus the derivative of ``E + p A`` with the deformation).
    Returns ``(g as [xx, yy, xy], max row norm)``.
    """
    g = -area * np.array([stress[0] + pressure, stress[1] + pressure, stress[2]])
    g = np.where(cell_mask, g, 0.0) / cell_factor
    return g, float(max(abs(g[0]), np.hypot(g[2], g[1])))


def cell_strain(relaxed, g, area, pressure, cell_mask, cell_factor, max_strain_step,
                compression):
    """The strain ``[e_xx, e_yy, e_xy]`` of one cell step (module docstring).

    ``relaxed`` the relaxed elastic constants (3 x 3 Voigt, per area), ``g``
    :func:`cell_force`'s, ``compression`` the last even compression (0: none).
    Returns ``(strain, compression)``; RuntimeError if the step is not finite.
    """
    free = np.flatnonzero(cell_mask)
    strain = np.zeros(3)
    stiffness = relaxed[np.ix_(free, free)]
    stable = bool(np.all(np.linalg.eigvalsh(0.5 * (stiffness + stiffness.T)) > 0.0))
    if stable:
        # s + p I = -g cell_factor / A on the free strains; e = -C^-1 (s + p I)
        strain[free] = np.linalg.solve(stiffness, g[free] * cell_factor / area)
        compression = 0.0
    else:
        # no stiffness to go by (unjammed, or unstable): compress (or dilate) evenly
        # by a growing strain, as jam does below phi_J
        compression = min(2.0 * compression or 1e-4, max_strain_step)
        stress = -g * cell_factor / area          # s + p I
        direction = -1.0 if stress[0] + stress[1] > 0.0 else 1.0   # s + p > 0: compress
        strain[:2] = np.where(np.asarray(cell_mask[:2]), direction * compression, 0.0)
    largest = float(np.abs(strain).max(initial=0.0))
    if not np.isfinite(largest):
        raise RuntimeError("Newton: the cell step is not finite: use "
                           "ase_granular.optimize.FIRE with pressure=")
    if largest > max_strain_step:
        strain *= max_strain_step / largest
    if stable:
        change = float(np.abs(stiffness @ strain[free]).max(initial=0.0))
        now = -0.5 * (g[0] + g[1]) * cell_factor / area - pressure
        limit = 0.5 * max(abs(pressure), abs(now))
        if limit > 0.0 and change > limit:
            strain *= limit / change
    return strain, compression

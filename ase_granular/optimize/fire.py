"""The compiled FIRE: discs at fixed cell, or discs and cell at a fixed 2D pressure.

Layer: minimisers (:mod:`ase_granular.optimize`), on the calculator's public
seams (its :class:`~ase_granular.neighbours.PairView` and the list's
:class:`~ase_granular.neighbours.ReuseBound`).  FIRE (Bitzek, Koskinen,
Gähler, Moseler and Gumbsch, PRL 97, 170201, 2006) runs as two compiled
loops, as JAX-MD separates ``fire_descent`` and ``fire_descent_box``:
:func:`fire_fixed_cell` moves the discs; :func:`fire_free_cell` moves discs
and cell at a fixed 2D pressure ``p``, minimising ``E + p A``, with the cell
``H = H_ref F`` (rows, ``a1`` kept along x), ``cell_factor * F`` its
coordinates and ``F^-T (W - p A I) / cell_factor`` their generalised force
(``W = sum D (x) f`` the virial: minus the gradient of the enthalpy).  Both
take the step of ``ase.optimize.FIRE`` without downhill check (convergence:
every generalised force row below ``fmax``; velocity mixing, :func:`fire_mix`;
a move capped at ``maxstep``, global norm) and leave the loop only when
converged, out of steps, or past the list's reuse bound
(:func:`~ase_granular.neighbours.still_complete`), for the calculator to
rebuild the list.  FIRE needs no energy, so none is summed.  Derivation of
the fixed-pressure force: ``docs/theory.md``, section "FIRE at fixed pressure".

With the positions' low parts present (``atoms.arrays["positions_lo"]``,
:mod:`ase_granular.extended`), a fixed-cell run takes the same steps with the
positions in double-double: each step's forces from the calculator, whose
overlaps are then formed in double-double, and the move added exactly
(:func:`fire_extended_step` in a Python loop, one calculator call a step).
Below the double-precision floor that is FIRE for a packing that rearranges,
where Newton's refinement cannot follow it.  At fixed pressure the cell
would move in double, so low parts are refused there.
"""
from typing import NamedTuple

import numpy as np
from ase.optimize.optimize import DEFAULT_MAX_STEPS, Optimizer
from numba import prange

from ..analysis import contact_network, mean_diameter, model_parameters
from ..calculator import granular_calculator
from ..cell import cartesian, inverse_2x2, to_cartesian
from ..contact import stiffness_array
from ..extended import add_displacement
from ..io import RadiiTrajectory
from ..jit import inline, jit, pjit
from ..kernels import (accumulate_forces_virial, add_forces, disc_virial,
                       forces_chunked)
from ..neighbours import moved, still_complete, strain_since_build
from .cellstep import DILATION_ONLY, check_pressure, checked_cell_mask, default_cell_factor
from .protocol import GranularOptimizer, refuse_low_parts, require_plain_atoms

CONVERGED, OUT_OF_STEPS, LIST_EXPIRED = 0, 1, 2
GO_ON = -1                  # fire_step: take the step
_EPS = float(np.finfo(float).eps)


class FireParameters(NamedTuple):
    """FIRE's constants (ASE's names): largest time step, steps before it may grow,
    its growth and cut factors, the initial mixing and its decay, the cap on a move."""

    dtmax: float
    n_min: int
    finc: float
    fdec: float
    astart: float
    fa: float
    maxstep: float


class FireState(NamedTuple):
    """FIRE's state between steps: time step ``dt``, mixing ``a``, downhill steps
    since the last restart ``n_pos``, and whether a first step was taken."""

    dt: float
    a: float
    n_pos: int
    started: bool


class CellParameters(NamedTuple):
    """Fixed-pressure relaxation: 2D ``pressure`` (energy per area), the scale
    ``cell_factor`` of the cell coordinates, which strains are free, and
    ``dilation``: the normal strains move together, the cell's size only
    (``cell_mask=`` :data:`~ase_granular.optimize.cellstep.DILATION_ONLY`)."""

    pressure: float
    cell_factor: float
    free_xx: bool
    free_yy: bool
    free_xy: bool
    dilation: bool = False


# ------------------------------------------------------------------ one FIRE step
@inline
def fire_mix(state, params, vf, vv, ff):
    """FIRE's velocity update ``v <- c1 v + c2 f`` (mixing, then ``v += dt f``).

    ``vf = v . f``, ``vv = |v|^2``, ``ff = |f|^2`` over all coordinates.
    Returns ``(c1, c2, new state)``.
    """
    dt, a, n_pos = state.dt, state.a, state.n_pos
    c1, c2 = 1.0, 0.0
    if state.started:
        if vf > 0.0:
            c1, c2 = 1.0 - a, a * np.sqrt(vv) / np.sqrt(ff)
            if n_pos > params.n_min:
                dt = min(dt * params.finc, params.dtmax)
                a *= params.fa
            n_pos += 1
        else:
            c1 = 0.0
            a = params.astart
            dt *= params.fdec
            n_pos = 0
    return c1, c2 + dt, FireState(dt, a, n_pos, True)


@inline
def _move_scale(c1, c2, vv, vf, ff, dt, maxstep):
    """``(scale, |v_new|)``: the move is ``scale * v_new``, capped at ``maxstep``.

    ``|v_new|^2`` of ``v_new = c1 v + c2 f`` follows from the sums, so the cap
    is known before the pass that updates ``v``.
    """
    speed = np.sqrt(max(c1 * c1 * vv + 2.0 * c1 * c2 * vf + c2 * c2 * ff, 0.0))
    step = dt * speed
    return (dt if step <= maxstep else dt * maxstep / step), speed


@inline
def fire_step(state, params, fm2, ff, vf, vv, fmax2, steps, max_steps):
    """The part of a FIRE step both loops share, after the forces.

    ``fm2`` is the largest squared generalised force row, ``ff, vf, vv`` the
    sums of :func:`fire_mix`.  Returns ``(status, c1, c2, scale, |v_new|,
    state)``: ``CONVERGED`` or ``OUT_OF_STEPS`` (then stop), or ``GO_ON``
    with the velocity update ``v <- c1 v + c2 f`` and the move
    ``scale * v_new`` (:func:`_move_scale`).
    """
    if fm2 < fmax2:
        return CONVERGED, 0.0, 0.0, 0.0, 0.0, state
    if steps >= max_steps:
        return OUT_OF_STEPS, 0.0, 0.0, 0.0, 0.0, state
    c1, c2, state = fire_mix(state, params, vf, vv, ff)
    scale, speed = _move_scale(c1, c2, vv, vf, ff, state.dt, params.maxstep)
    return GO_ON, c1, c2, scale, speed, state


@jit
def _fire_step_called(state, params, fm2, ff, vf, vv, fmax2, steps, max_steps):
    """:func:`fire_step` as a call, not inlined: for the threaded loop, where numba's
    parallel array analysis fails on its inlined tuples (numba 0.68)."""
    return fire_step(state, params, fm2, ff, vf, vv, fmax2, steps, max_steps)


@inline
def _disc_sums_range(f, vel, lo, hi):
    """``(max |f_i|^2, |f|^2, v . f, |v|^2)`` over discs ``lo..hi``."""
    fm2 = ff = vf = vv = 0.0
    for q in range(lo, hi):
        f2 = f[q, 0] * f[q, 0] + f[q, 1] * f[q, 1]
        fm2 = max(fm2, f2)
        ff += f2
        vf += vel[q, 0] * f[q, 0] + vel[q, 1] * f[q, 1]
        vv += vel[q, 0] * vel[q, 0] + vel[q, 1] * vel[q, 1]
    return fm2, ff, vf, vv


@inline
def _disc_sums(f, vel):
    """``(max |f_i|^2, |f|^2, v . f, |v|^2)`` over the discs."""
    return _disc_sums_range(f, vel, 0, f.shape[0])


@inline
def _chunked_disc_sums(f, vel, d_lo, part):
    """:func:`_disc_sums` in the chunks ``d_lo`` (a thread each under :data:`pjit`), summed
    in chunk order; ``part`` (chunks x 4) is scratch.  One chunk gives
    :func:`_disc_sums`' bits."""
    chunks = d_lo.shape[0] - 1
    for t in prange(chunks):
        part[t, 0], part[t, 1], part[t, 2], part[t, 3] = _disc_sums_range(f, vel, d_lo[t],
                                                                          d_lo[t + 1])
    fm2 = ff = vf = vv = 0.0
    for t in range(chunks):
        fm2 = max(fm2, part[t, 0])
        ff += part[t, 1]
        vf += part[t, 2]
        vv += part[t, 3]
    return fm2, ff, vf, vv


@inline
def _new_velocity(vel, f, q, c1, c2):
    """``v <- c1 v + c2 f`` for disc ``q``, in place; its force is then zeroed,
    ready for the next step's force pass.  Returns the new velocity."""
    vx = c1 * vel[q, 0] + c2 * f[q, 0]
    vy = c1 * vel[q, 1] + c2 * f[q, 1]
    vel[q, 0] = vx
    vel[q, 1] = vy
    f[q, 0] = 0.0
    f[q, 1] = 0.0
    return vx, vy


# ------------------------------------------------------------------ the two loops
@inline
def _plain(state):
    """A :class:`FireState` as a plain tuple ``(dt, a, n_pos, started)``, for returning.

    Boxing a named tuple calls Python code (its class's ``__new__``, and the
    unpickling of the class), where numba does not check for an exception: a
    Ctrl-C landing there killed the process.  A plain tuple boxes in C.
    """
    return state.dt, state.a, state.n_pos, state.started


@inline
def _fire_fixed_cell(pairs, bound, vel, params, state, fmax2, max_steps, plan, threaded):
    """The loop of :func:`fire_fixed_cell`, its disc loops in the chunks of ``plan`` (a
    :class:`~ase_granular.threads.ChunkPlan` of the list) and, if ``threaded`` (a
    constant), its forces too (:func:`~ase_granular.kernels.forces_chunked`); one chunk
    and not ``threaded`` is the serial loop."""
    n = pairs.x_nc.shape[0]
    x = pairs.x_nc.copy()
    pairs = moved(pairs, x, pairs.offset_sc, pairs.cell)
    f = np.zeros((n, 2))          # zeroed again in each move pass, once used
    d_lo = plan[1]
    chunks = d_lo.shape[0] - 1
    part = np.zeros((chunks, 4))
    strain = strain_since_build(bound, pairs.cell)
    x_build = cartesian(bound.s_build_nc, pairs.cell, np.empty((n, 2)))
    xabs = 0.0
    for q in range(n):
        xabs = max(xabs, abs(x[q, 0]), abs(x[q, 1]))
    slack = 4.0 * _EPS * (xabs + bound.skin)    # rounding of a position update, generously
    u_bound = np.inf            # a bound on the largest displacement since the build
    steps = 0
    while True:
        if threaded:
            forces_chunked(pairs, f, plan, False)
        else:
            add_forces(pairs, f)
        fm2, ff, vf, vv = _chunked_disc_sums(f, vel, d_lo, part)
        if threaded:
            status, c1, c2, scale, speed, state = _fire_step_called(state, params, fm2, ff, vf,
                                                                    vv, fmax2, steps, max_steps)
        else:
            status, c1, c2, scale, speed, state = fire_step(state, params, fm2, ff, vf, vv,
                                                            fmax2, steps, max_steps)
        if status != GO_ON:
            break
        u_bound += scale * speed * (1.0 + 1e-12) + slack
        steps += 1
        if still_complete(bound, u_bound * u_bound, strain):
            for t in prange(chunks):
                for q in range(d_lo[t], d_lo[t + 1]):
                    vx, vy = _new_velocity(vel, f, q, c1, c2)
                    x[q, 0] += scale * vx
                    x[q, 1] += scale * vy
            continue
        for t in prange(chunks):     # the exact largest displacement since the build
            m2 = 0.0
            for q in range(d_lo[t], d_lo[t + 1]):
                vx, vy = _new_velocity(vel, f, q, c1, c2)
                px = x[q, 0] + scale * vx
                py = x[q, 1] + scale * vy
                x[q, 0] = px
                x[q, 1] = py
                ux = px - x_build[q, 0]
                uy = py - x_build[q, 1]
                m2 = max(m2, ux * ux + uy * uy)
            part[t, 0] = m2
        umax2 = 0.0
        for t in range(chunks):
            umax2 = max(umax2, part[t, 0])
        u_bound = np.sqrt(umax2)
        if not still_complete(bound, umax2, strain):
            status = LIST_EXPIRED
            break
    return status, steps, _plain(state), x


@jit
def fire_fixed_cell(pairs, bound, vel, params, state, fmax2, max_steps):
    """Up to ``max_steps`` FIRE steps at fixed cell from the positions of ``pairs``.

    ``vel`` (N x 2, internal order) is updated in place.  Returns
    ``(status, steps, state, x_nc)`` with the new positions (internal order,
    each disc at its list image); ``state`` the fields of a :class:`FireState`
    as a plain tuple (:func:`_plain`).

    No disc moves further in a step than the whole move vector, ``scale |v|``,
    plus the rounding of its new position; while the running sum of those
    bounds keeps the list complete, the exact largest displacement is not
    needed (near a minimum, most steps).
    """
    n = pairs.x_nc.shape[0]
    one = (np.array([0, 0], np.int64), np.array([0, n], np.int64), np.zeros(2, np.int64))
    return _fire_fixed_cell(pairs, bound, vel, params, state, fmax2, max_steps, one, False)


@pjit
def fire_fixed_cell_threaded(pairs, bound, vel, params, state, fmax2, max_steps, e_lo, d_lo,
                             s_off):
    """:func:`fire_fixed_cell` in the chunks of a :class:`~ase_granular.threads.ChunkPlan`
    of the list, a thread each: the same steps, each force and sum to round-off."""
    return _fire_fixed_cell(pairs, bound, vel, params, state, fmax2, max_steps,
                            (e_lo, d_lo, s_off), True)


@jit
def fire_extended_step(f, vel, params, state, fmax2, steps, max_steps):
    """One FIRE step on the forces ``f`` (N x 2, the user's order, from positions in
    double-double), the third loop's body: the loop itself is in Python
    (:meth:`FIRE._advance_extended`), one calculator call a step.

    ``vel`` is updated in place and ``f`` zeroed.  Returns ``(status, state, u)``:
    ``status`` as :func:`fire_step`'s, ``state`` a plain tuple (:func:`_plain`) and
    ``u`` the move, ``scale * v_new`` (zeros unless ``GO_ON``), for
    :func:`ase_granular.extended.add_displacement` to add exactly.
    """
    n = f.shape[0]
    fm2, ff, vf, vv = _disc_sums(f, vel)
    status, c1, c2, scale, speed, state = fire_step(state, params, fm2, ff, vf, vv, fmax2,
                                                    steps, max_steps)
    u = np.zeros((n, 2))
    if status == GO_ON:
        for q in range(n):
            vx, vy = _new_velocity(vel, f, q, c1, c2)
            u[q, 0] = scale * vx
            u[q, 1] = scale * vy
    return status, _plain(state), u


@jit
def _reference_forces(f, lo, hi, F):
    """Discs ``lo..hi``: the forces on the reference positions ``x F^-1``, ``f F^T``, in
    place; returns the largest squared Cartesian force (what ``fmax`` bounds).

    A call, not inlined, in the threaded loop (numba's parallel array analysis
    fails on the inlined tuples, 0.68), as :func:`_cell_move`."""
    f00, f01, f10, f11 = F[0, 0], F[0, 1], F[1, 0], F[1, 1]
    true2 = 0.0
    for q in range(lo, hi):
        fx, fy = f[q, 0], f[q, 1]
        true2 = max(true2, fx * fx + fy * fy)
        f[q, 0] = fx * f00 + fy * f01
        f[q, 1] = fx * f10 + fy * f11
    return true2


@jit
def _cell_move(vel, f, s, x, s_build, lo, hi, c1, c2, scale, Bri, B):
    """Discs ``lo..hi`` of a fixed-pressure step: velocities, then ``s += dx B_ref^-1``
    (``Bri``), ``x = s B``; returns the largest squared move since the build."""
    Brit = ((Bri[0, 0], Bri[0, 1]), (Bri[1, 0], Bri[1, 1]))   # locals, not reloaded
    Bt = ((B[0, 0], B[0, 1]), (B[1, 0], B[1, 1]))
    m2 = 0.0
    for q in range(lo, hi):
        vx, vy = _new_velocity(vel, f, q, c1, c2)
        sx, sy = to_cartesian(scale * vx, scale * vy, Brit)
        sx += s[q, 0]
        sy += s[q, 1]
        s[q, 0] = sx
        s[q, 1] = sy
        x[q, 0], x[q, 1] = to_cartesian(sx, sy, Bt)
        ux, uy = to_cartesian(sx - s_build[q, 0], sy - s_build[q, 1], Bt)
        m2 = max(m2, ux * ux + uy * uy)
    return m2


@inline
def _fire_free_cell(pairs, bound, s, B_ref, F, vel, vel_cell, params, state, cellp, fmax2,
                    max_steps, plan, threaded):
    """The loop of :func:`fire_free_cell`, its disc loops in the chunks of ``plan`` and, if
    ``threaded`` (a constant), its forces too (as :func:`_fire_fixed_cell`)."""
    n = s.shape[0]
    f = np.zeros((n, 2))        # generalised forces on the discs
    g = np.zeros((2, 2))        # generalised force on cell_factor * F
    w = np.empty(3)
    d_lo = plan[1]
    chunks = d_lo.shape[0] - 1
    part = np.zeros((chunks, 4))
    B = _matmul_2x2(B_ref, F)
    x = cartesian(s, B, np.empty((n, 2)))
    offsets = cartesian(pairs.shift_sc, B, np.empty_like(pairs.shift_sc))
    Bri = inverse_2x2(B_ref)
    cf = cellp.cell_factor
    steps = 0
    while True:
        w[:] = 0.0
        if threaded:
            _, oxx, oyy, oxy = forces_chunked(moved(pairs, x, offsets, B), f, plan, False)
            for t in prange(chunks):
                part[t, 0], part[t, 1], part[t, 2] = disc_virial(x, f, d_lo[t], d_lo[t + 1])
            w[0], w[1], w[2] = oxx, oyy, oxy
            for t in range(chunks):
                w[0] += part[t, 0]
                w[1] += part[t, 1]
                w[2] += part[t, 2]
        else:
            accumulate_forces_virial(moved(pairs, x, offsets, B), f, w)
        # d(E + pA)/dF = F^-T (p A I - W): W = sum D (x) f is -A times the stress
        area = abs(B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0])
        Fi = inverse_2x2(F)
        pa = cellp.pressure * area
        g[0, 0] = (Fi[0, 0] * (w[0] - pa) + Fi[1, 0] * w[2]) / cf if cellp.free_xx else 0.0
        g[1, 1] = (Fi[0, 1] * w[2] + Fi[1, 1] * (w[1] - pa)) / cf if cellp.free_yy else 0.0
        g[1, 0] = (Fi[0, 1] * (w[0] - pa) + Fi[1, 1] * w[2]) / cf if cellp.free_xy else 0.0
        g[0, 1] = 0.0              # a1 stays along x: no rotation of the cell
        if cellp.dilation:         # the size only: the force's projection on F = t I
            g[0, 0] = g[1, 1] = 0.5 * (g[0, 0] + g[1, 1])
        for t in prange(chunks):   # force on the reference positions x F^-1: f F^T
            part[t, 3] = _reference_forces(f, d_lo[t], d_lo[t + 1], F)
        true2 = 0.0
        for t in range(chunks):
            true2 = max(true2, part[t, 3])
        _, ff, vf, vv = _chunked_disc_sums(f, vel, d_lo, part)
        fm2 = max(true2, g[0, 0] ** 2 + g[0, 1] ** 2, g[1, 0] ** 2 + g[1, 1] ** 2)
        for r in range(2):
            for c in range(2):
                ff += g[r, c] * g[r, c]
                vf += vel_cell[r, c] * g[r, c]
                vv += vel_cell[r, c] * vel_cell[r, c]
        if threaded:
            status, c1, c2, scale, _, state = _fire_step_called(state, params, fm2, ff, vf, vv,
                                                                fmax2, steps, max_steps)
        else:
            status, c1, c2, scale, _, state = fire_step(state, params, fm2, ff, vf, vv, fmax2,
                                                        steps, max_steps)
        if status != GO_ON:
            break
        for r in range(2):
            for c in range(2):
                vel_cell[r, c] = c1 * vel_cell[r, c] + c2 * g[r, c]
        F += scale * vel_cell / cf
        B = _matmul_2x2(B_ref, F)
        cartesian(pairs.shift_sc, B, offsets)
        # positions: x_ref += dx  <=>  s += dx B_ref^-1 (s = x_ref B_ref^-1);
        # in the same pass, x = s B and the largest move since the build
        for t in prange(chunks):
            part[t, 0] = _cell_move(vel, f, s, x, bound.s_build_nc, d_lo[t], d_lo[t + 1], c1, c2,
                                    scale, Bri, B)
        umax2 = 0.0
        for t in range(chunks):
            umax2 = max(umax2, part[t, 0])
        steps += 1
        if not still_complete(bound, umax2, strain_since_build(bound, B)):
            status = LIST_EXPIRED
            break
    return status, steps, _plain(state)


@jit
def fire_free_cell(pairs, bound, s, B_ref, F, vel, vel_cell, params, state, cellp, fmax2,
                   max_steps):
    """Up to ``max_steps`` FIRE steps at fixed 2D pressure, in place on ``s``, ``F``, velocities.

    The cell in the list's basis is ``B = B_ref F``; ``s`` are the discs'
    fractional coordinates in it (internal order), ``vel_cell`` the velocity
    of ``cell_factor * F``.  Returns ``(status, steps, state)``, ``state`` as
    :func:`_plain` gives it.
    """
    n = s.shape[0]
    one = (np.array([0, 0], np.int64), np.array([0, n], np.int64), np.zeros(2, np.int64))
    return _fire_free_cell(pairs, bound, s, B_ref, F, vel, vel_cell, params, state, cellp,
                           fmax2, max_steps, one, False)


@pjit
def fire_free_cell_threaded(pairs, bound, s, B_ref, F, vel, vel_cell, params, state, cellp,
                            fmax2, max_steps, e_lo, d_lo, s_off):
    """:func:`fire_free_cell` in the chunks of a :class:`~ase_granular.threads.ChunkPlan` of
    the list, a thread each: the same steps, each force and sum to round-off."""
    return _fire_free_cell(pairs, bound, s, B_ref, F, vel, vel_cell, params, state, cellp,
                           fmax2, max_steps, (e_lo, d_lo, s_off), True)


@jit
def _matmul_2x2(A, B):
    out = np.empty((2, 2))
    for r in range(2):
        for c in range(2):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c]
    return out


class FIRE(GranularOptimizer, RadiiTrajectory, Optimizer):
    """FIRE (Bitzek et al., PRL 97, 170201, 2006) for GranularCalculator, compiled.

    Drop-in for ``ase.optimize.FIRE`` on an Atoms whose calculator is a
    :class:`~ase_granular.GranularCalculator` (no constraints, no filters):
    the same parameters and defaults, the same steps (ASE's algorithm without
    ``downhill_check``), ``run(fmax, steps)`` / ``irun``, logfile, trajectory and
    observers.  Without logfile and observers, steps run in one compiled loop
    that returns to Python only when the neighbour list must be rebuilt; with
    them, it returns after every step so that they see every step.
    ``irun`` yields once per such return.

    **Fixed pressure.** ``pressure=p`` (2D pressure, energy per area, i.e. ``-(s_xx + s_yy)/2 * Lz``
    in ASE stress units) relaxes the cell in the plane too, minimising
    ``E + p A``: ``cell_mask = (xx, yy, xy)`` chooses which strains are free
    (``xy`` is the simple shear that changes the tilt), ``cell_factor``
    (default ``sqrt(N)``, :func:`~ase_granular.optimize.cellstep.default_cell_factor`;
    ASE's ``UnitCellFilter`` takes N) scales the cell coordinates.  At
    convergence every disc force and every row of ``F^-T (p A I - W) /
    cell_factor`` (``W`` the virial) is below ``fmax``, so the stress is
    ``-p`` on the diagonal and 0 off it to within ``fmax * cell_factor / A``.
    The log shows the energy, not the enthalpy.

    **Positions in double-double.** With ``atoms.arrays["positions_lo"]`` at
    fixed cell, every step is the same but runs from Python, one calculator
    call each (the forces from the double-double overlaps), and moves both
    parts exactly (the module docstring); 10 to 20 times the cost of a compiled
    step (338 against 26 us at N = 1024, 877 against 84 us at N = 4096).  At
    fixed pressure low parts are refused (ValueError).

    Parameters
    ----------
    atoms : ase.Atoms
        With a GranularCalculator and no constraints.
    restart, logfile, trajectory, dt, maxstep, dtmax, Nmin, finc, fdec, astart, fa, a
        As ``ase.optimize.FIRE``.
    pressure : float, optional
        2D pressure (energy per area): relax the cell in the plane too.
    cell_mask : (bool, bool, bool) or "dilation"
        Which strains ``(xx, yy, xy)`` are free at fixed pressure, or the
        dilation only (:data:`~ase_granular.optimize.cellstep.DILATION_ONLY`).
    cell_factor : float, optional
        Scale of the cell coordinates (default ``sqrt(N)``).

    Notes
    -----
    Time steps: the defaults are ASE's (``dtmax = 1``), which is unstable for
    stiff contacts (``k = 1`` discs of unit mass: the largest vibration
    frequency is about 2) and makes FIRE restart over and over; at fixed
    pressure below about 1e-4 the cell then barely converges.
    ``FIRE(atoms, **ase_granular.optimize.fire_parameters(atoms))`` takes
    ``dt``, ``dtmax`` and ``maxstep`` from the contact stiffness, which
    converges where the defaults restart over and over.
    """

    fire_like = True        # the optimiser protocol: relax may choose its time steps

    def __init__(self, atoms, restart=None, logfile="-", trajectory=None, dt=0.1,
                 maxstep=None, dtmax=1.0, Nmin=5, finc=1.1, fdec=0.5, astart=0.1,
                 fa=0.99, a=0.1, pressure=None, cell_mask=(True, True, True),
                 cell_factor=None, **kwargs):
        require_plain_atoms(atoms, "FIRE", "ase.optimize.FIRE")
        granular_calculator(atoms, "ase_granular.optimize.FIRE")
        if atoms.constraints:
            raise ValueError("ase_granular.optimize.FIRE does not support constraints "
                             f"({atoms.constraints}): remove them, or use ase.optimize.FIRE")
        pressure = check_pressure(pressure)
        self.dt = float(dt)
        self.maxstep = float(self.defaults["maxstep"] if maxstep is None else maxstep)
        self.dtmax, self.Nmin, self.finc, self.fdec = dtmax, Nmin, finc, fdec
        self.astart, self.fa, self.a = astart, fa, a
        self.Nsteps = 0
        self.pressure = pressure
        self.cell_mask = checked_cell_mask(cell_mask)
        self.cell_factor = float(default_cell_factor(len(atoms)) if cell_factor is None
                                 else cell_factor)
        self._logs = logfile is not None   # ASE wraps even None in a Log object
        super().__init__(atoms, restart, logfile, trajectory, **kwargs)

    @property
    def vel(self):
        """FIRE's disc velocities (N x 2, the user's disc order), or None before a step."""
        if self._vel_internal is not None and self._vel_stale:
            self._vel_user = np.empty_like(self._vel_internal)
            self._vel_user[self._vel_order] = self._vel_internal
            self._vel_stale = False
        return self._vel_user

    @vel.setter
    def vel(self, value):
        self._vel_user = value
        # the compiled loop's copy in the list's order, valid while the list is
        # not rebuilt (a build replaces nl.order: the copy keeps its own)
        self._vel_internal = self._vel_list = self._vel_order = None
        self._vel_builds = -1
        self._vel_stale = False

    def initialize(self):
        self.vel = None
        self.vel_cell = np.zeros((2, 2))
        self._started = False
        self._H_ref = self.atoms.cell.array[:2, :2].copy()
        self._F = np.eye(2)

    def read(self):
        self.initialize()
        vel, self.dt = self.load()
        self.vel = np.asarray(vel, dtype=float).reshape(len(self.atoms), 2)
        self._started = True

    def step(self):
        """One FIRE step (as ``ase.optimize.FIRE.step``)."""
        self._advance(1, fmax2=-1.0)

    def irun(self, fmax=0.05, steps=DEFAULT_MAX_STEPS):
        self.fmax = fmax
        self.max_steps = self.nsteps + steps
        per_step = self._logs or bool(self.observers)
        if self.nsteps == 0 and per_step:
            self.log(self.optimizable.get_gradient())
            self.call_observers()
        while True:
            # the compiled loop tests convergence before each step, so a call
            # with no steps left still answers whether the state is converged
            todo = min(1, self.max_steps - self.nsteps) if per_step else \
                self.max_steps - self.nsteps
            status, done = self._advance(todo, fmax * fmax)
            self.nsteps += done
            if done and per_step:
                self.log(self.optimizable.get_gradient())
                self.call_observers()
            # converged as the user measures it: at the written-back positions
            # (rounding can lift a force over an fmax near the precision floor)
            converged = status == CONVERGED and (done == 0 or self._user_converged(fmax))
            yield converged
            if converged or self.nsteps >= self.max_steps:
                return

    def _user_converged(self, fmax):
        """Whether ``atoms.get_forces()`` (and at fixed pressure the cell's force) meet ``fmax``."""
        if self.pressure is not None:
            return True          # the generalised forces were tested; see the class notes
        forces = self.atoms.get_forces()
        return bool(np.einsum("ij,ij->i", forces, forces).max(initial=0.0) < fmax * fmax)

    def _advance(self, max_steps, fmax2):
        """Compiled steps from the current state of the atoms; write the result back.

        Returns ``(status, steps taken)``.  The neighbour list is brought up to
        date first (rebuilt if the last call left it expired).
        """
        atoms = self.atoms
        calc = atoms.calc
        if atoms.constraints:      # checked at every run and step: they may come later
            raise ValueError("ase_granular.optimize.FIRE does not support constraints "
                             f"({atoms.constraints}): remove them, or use ase.optimize.FIRE")
        granular_calculator(atoms, "ase_granular.optimize.FIRE")
        free = self.pressure is not None
        if "positions_lo" in atoms.arrays:
            if free:
                refuse_low_parts(atoms, "ase_granular.optimize.FIRE at fixed pressure")
            return self._advance_extended(max_steps, fmax2)
        if free and not np.allclose(atoms.cell.array[:2, :2], self._H_ref @ self._F,
                                    rtol=1e-12, atol=0):
            raise RuntimeError("the cell was changed outside the optimiser")
        pairs = calc.pair_view(atoms)
        nl = calc.neighbour_list
        bound = nl.reuse_bound
        if self._vel_list is nl and self._vel_builds == nl.builds:
            vel = self._vel_internal       # same list, same order: no reordering
        else:
            vel = np.zeros((len(atoms), 2)) if self.vel is None else self.vel[nl.order]
        state = FireState(self.dt, self.a, self.Nsteps, self._started)
        params = self._parameters()
        x_old = pairs.x_nc
        plan = calc.chunk_plan()
        if free:
            B_old = pairs.cell
            s = x_old @ np.linalg.inv(B_old)
            F = self._F.copy()
            B_ref = B_old @ np.linalg.inv(F)
            dilation = self.cell_mask == DILATION_ONLY
            flags = (True, True, False) if dilation else self.cell_mask
            cellp = CellParameters(float(self.pressure), self.cell_factor, *flags, dilation)
            args = (pairs, bound, s, B_ref, F, vel, self.vel_cell, params, state, cellp, fmax2,
                    max_steps)
            status, done, state = fire_free_cell(*args) if plan is None else \
                fire_free_cell_threaded(*args, *plan)
        else:
            if plan is None:
                status, done, state, x_new = fire_fixed_cell(pairs, bound, vel, params, state,
                                                             fmax2, max_steps)
            else:
                status, done, state, x_new = fire_fixed_cell_threaded(
                    pairs, bound, vel, params, state, fmax2, max_steps, *plan)
        state = FireState(*state)
        self.dt, self.a, self.Nsteps = float(state.dt), float(state.a), int(state.n_pos)
        self._started = bool(state.started)
        self._vel_internal, self._vel_list, self._vel_builds = vel, nl, nl.builds
        self._vel_order = nl.order
        self._vel_stale = True
        if done:
            positions = atoms.arrays["positions"]   # in place, as Atoms.set_positions does
            if free:
                H_new = self._H_ref @ F
                M = np.linalg.solve(atoms.cell.array[:2, :2], H_new)
                _write_free_cell(positions, nl.order, x_old, s @ (B_ref @ F), M)
                cell = atoms.cell.array.copy()
                cell[:2, :2] = H_new
                atoms.set_cell(cell)
                self._F = F
            else:
                _write_fixed_cell(positions, nl.order, x_old, x_new)
        if self.restart is not None:
            self.dump((self.vel, self.dt))
        return status, done

    def _advance_extended(self, max_steps, fmax2):
        """:meth:`_advance` with the positions in double-double, at fixed cell: each step's
        forces from the calculator (the overlaps in double-double), the step
        :func:`fire_extended_step`'s, the move added exactly
        (:func:`ase_granular.extended.add_displacement`)."""
        atoms = self.atoms
        vel = np.zeros((len(atoms), 2)) if self.vel is None else \
            np.array(self.vel, dtype=float).reshape(len(atoms), 2)
        state = (self.dt, self.a, self.Nsteps, self._started)
        params = self._parameters()
        done = 0
        while True:
            f = np.ascontiguousarray(atoms.get_forces()[:, :2])
            status, state, u = fire_extended_step(f, vel, params, FireState(*state), fmax2,
                                                  done, max_steps)
            if status != GO_ON:
                break
            add_displacement(atoms, u)
            done += 1
        self.dt, self.a, self.Nsteps = float(state[0]), float(state[1]), int(state[2])
        self._started = bool(state[3])
        self.vel = vel
        if self.restart is not None:
            self.dump((self.vel, self.dt))
        return status, done

    def _parameters(self):
        return FireParameters(float(self.dtmax), int(self.Nmin), float(self.finc),
                              float(self.fdec), float(self.astart), float(self.fa),
                              float(self.maxstep))


@jit
def _write_fixed_cell(positions, order, x_old, x_new):
    """The optimiser's moves into the user's positions, in place (z untouched):
    ``p_u += x_new - x_old``, which keeps every disc at the user's periodic image."""
    for k in range(order.shape[0]):
        u = order[k]
        positions[u, 0] += x_new[k, 0] - x_old[k, 0]
        positions[u, 1] += x_new[k, 1] - x_old[k, 1]


@jit
def _write_free_cell(positions, order, x_old, x_new, M):
    """Free cell: ``p_u = x_new + (p_u - x_old) M``.

    ``p_u - x_old`` is the lattice vector from the list's image of a disc to
    the user's, and ``M = H_old^-1 H_new`` deforms it with the cell.
    """
    for k in range(order.shape[0]):
        u = order[k]
        ix, iy = to_cartesian(positions[u, 0] - x_old[k, 0], positions[u, 1] - x_old[k, 1], M)
        positions[u, 0] = x_new[k, 0] + ix
        positions[u, 1] = x_new[k, 1] + iy


# ------------------------------------------------------------------ relaxation
def fire_parameters(atoms):
    """Time steps for FIRE-like optimisers (``dt``, ``dtmax``, ``maxstep``), from the contacts.

    FIRE moves discs of unit mass; its step is stable below ~2/omega_max.  The
    stiffest contact has stiffness ``phi''`` (:mod:`ase_granular.contact`) at
    the largest overlap (the median one for ``alpha < 2``, where ``phi''``
    diverges as contacts open), a few contacts per disc, so
    ``dtmax = 0.5 / sqrt(phi'')`` (0.5 for the harmonic model with ``k = 1``;
    larger for soft Hertzian contacts near jamming).  ``maxstep`` caps the
    norm of the whole move of one step at one mean diameter.
    """
    k, alpha = model_parameters(atoms)
    network = contact_network(atoms)
    delta = 1.0                # no contacts, or alpha = 2: the prefactor (alpha - 1) k
    if len(network) and alpha != 2.0:
        delta = network.overlap.max() if alpha > 2.0 else np.median(network.overlap)
    dtmax = 0.5 / float(np.sqrt(stiffness_array(delta, k, alpha)))
    return {"dt": 0.2 * dtmax, "dtmax": dtmax, "maxstep": mean_diameter(atoms)}

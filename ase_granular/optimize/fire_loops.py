"""The compiled FIRE loops: discs at fixed cell, or discs and cell at a fixed 2D pressure.

Layer: minimisers (:mod:`ase_granular.optimize`), on the calculator's public
seams (its :class:`~ase_granular.neighbours.PairView` and the list's
:class:`~ase_granular.neighbours.ReuseBound`).  As JAX-MD separates
``fire_descent`` and ``fire_descent_box``, :func:`fire_fixed_cell` moves the
discs and :func:`fire_free_cell` moves discs and cell at a fixed 2D pressure
``p``, minimising ``E + p A``, with the cell ``H = H_ref F`` (rows, ``a1``
kept along x), ``cell_factor * F`` its coordinates and
``F^-T (W - p A I) / cell_factor`` their generalised force (``W = sum D (x) f``
the virial: minus the gradient of the enthalpy).  Both take the step of
:mod:`ase_granular.optimize.fire_step` and leave the loop only when converged,
out of steps, or past the list's reuse bound
(:func:`~ase_granular.neighbours.still_complete`), for the calculator to
rebuild the list.  FIRE needs no energy, so none is summed.  Each has a
threaded twin on the same body (``*_threaded``): its disc loops and force
pass run in the chunks of a :class:`~ase_granular.threads.ChunkPlan`.
Derivation of the fixed-pressure force: ``docs/theory.md``, section "FIRE
at fixed pressure".
"""
import numpy as np
from numba import prange

from ..cell import cartesian, inverse_2x2, to_cartesian
from ..jit import inline, jit, pjit
from ..kernels import accumulate_forces_virial, add_forces, disc_virial, forces_chunked
from ..neighbours import moved, still_complete, strain_since_build
from .fire_step import (GO_ON, LIST_EXPIRED, _chunked_disc_sums, _fire_step_called,
                        _new_velocity, _plain, fire_step)

_EPS = float(np.finfo(float).eps)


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
    each disc at its list image); ``state`` the fields of a :class:`~ase_granular.optimize.fire_step.FireState`
    as a plain tuple (:func:`~ase_granular.optimize.fire_step._plain`).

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
    :func:`~ase_granular.optimize.fire_step._plain` gives it.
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

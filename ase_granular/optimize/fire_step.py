"""One FIRE step: its constants and state, the velocity mixing and the capped move.

Layer: minimisers (:mod:`ase_granular.optimize`).  The pieces every FIRE loop
shares (Bitzek, Koskinen, Gähler, Moseler and Gumbsch, PRL 97, 170201, 2006;
the step of ``ase.optimize.FIRE`` without downhill check), as JAX-MD names
its optimiser state: :class:`FireParameters` (ASE's constants),
:class:`FireState` (time step, mixing, downhill steps), :func:`fire_mix` (the
velocity update), :func:`fire_step` (convergence, then mixing and the cap on
a move), the sums over the discs it needs (one pass, or per chunk of discs
under threads), and :func:`fire_extended_step`, the body of the step for
positions in double-double.  The compiled loops that call them are in
:mod:`ase_granular.optimize.fire_loops`; the optimiser, in
:mod:`ase_granular.optimize.fire`.
"""
from typing import NamedTuple

import numpy as np
from numba import prange

from ..jit import inline, jit

CONVERGED, OUT_OF_STEPS, LIST_EXPIRED = 0, 1, 2   # how a loop ended
GO_ON = -1                  # fire_step: take the step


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


@inline
def _plain(state):
    """A :class:`FireState` as a plain tuple ``(dt, a, n_pos, started)``, for returning.

    Boxing a named tuple calls Python code (its class's ``__new__``, and the
    unpickling of the class), where numba does not check for an exception: a
    Ctrl-C landing there killed the process.  A plain tuple boxes in C.
    """
    return state.dt, state.a, state.n_pos, state.started


@jit
def fire_extended_step(f, vel, params, state, fmax2, steps, max_steps):
    """One FIRE step on the forces ``f`` (N x 2, the user's order, from positions in
    double-double), the third loop's body: the loop itself is in Python
    (:meth:`ase_granular.optimize.fire.FIRE._advance_extended`), one calculator call a step.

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

r"""A line search for the strong Wolfe conditions, a pure function of the caller's probe.

Layer: numerics, no physics: :func:`strong_wolfe` sees the line only through
the caller's ``probe(t)`` (what the energy, its slope and the force norm are
at ``x + t p``); :class:`~ase_granular.optimize.Newton` builds that probe
from the atoms (the backbone moved by ``t p``, the rattlers relaxed, the
energy change summed pair by pair) and calls it here.

The algorithm is that of J. Nocedal and S. J. Wright, *Numerical
Optimization*, 2nd ed., Springer 2006, Algorithms 3.5 (bracketing) and 3.6
(zoom), with cubic interpolation safeguarded as in their eq. 3.59
(:func:`cubic_minimiser`); a function of the line's callables and scalars,
as scipy's ``scalar_search_wolfe2`` is; and three departures for an energy
that is piecewise smooth and summed in floating point:

- the trial steps are ``t = 1, 2, 4, ...`` up to ``t_max`` (a Newton step
  first; doubling, not extrapolation, while the energy keeps falling), and
  ``t_max`` itself is accepted if it decreases the energy enough;
- below a noise floor (``t * slope <= noise``: the predicted decrease is
  within the rounding of the change) the energy cannot tell, and the step
  is accepted if it lowers the force norm instead;
- if the search ends without a step (its budget of probes spent, a value
  not finite, the noise floor without a lower force norm, or a bracket
  shrunk to a point), the probed step with the lowest change among those
  that meet sufficient decrease is taken: sufficient decrease without the
  curvature condition.
"""
import math
from typing import NamedTuple

import numpy as np

#: :attr:`LineSearch.status` with a step: the strong Wolfe conditions hold at it
WOLFE = "wolfe"
#: with a step: ``t_max``, sufficient decrease met, the energy still falling
LONGEST = "t_max"
#: with a step: below the noise floor, the force norm lower than at ``t = 0``
NOISE = "noise"
#: with a step: the best probed step with sufficient decrease (the search ended without one)
ARMIJO = "armijo"
#: without a step: the budget of probes spent
BUDGET = "budget"
#: without a step: a change not finite
NOT_FINITE = "not finite"
#: without a step: below the noise floor, the force norm not lower
STALLED = "stalled"
#: without a step: the zoom's bracket shrank to a point (within rounding)
COLLAPSED = "collapsed"
#: the statuses that come with a step
ACCEPTED = (WOLFE, LONGEST, NOISE, ARMIJO)


class LineSearch(NamedTuple):
    """What :func:`strong_wolfe` found.

    ``t`` the step accepted (None: none), ``last`` the last step probed (None:
    no probe; if it is not ``t``, the caller's state is at ``last``, and a
    caller that keeps its state at the probed point probes ``t`` again),
    ``evaluations`` the probes made, ``status`` why the search stopped (one
    of :data:`ACCEPTED` with a step, else :data:`BUDGET`,
    :data:`NOT_FINITE`, :data:`STALLED` or :data:`COLLAPSED`).
    """

    t: float | None
    last: float | None
    evaluations: int
    status: str


class _Point(NamedTuple):
    """A probed step: ``t``, the energy change from ``t = 0`` and the slope there."""

    t: float
    change: float
    g: float


def cubic_minimiser(a, fa, ga, b, fb, gb):
    """The minimiser of the cubic through ``(a, fa, ga)`` and ``(b, fb, gb)`` (values and
    slopes), kept a tenth of the interval from either end (Nocedal-Wright eq. 3.59).

    Without a real minimiser (or with one not finite) the midpoint; ``a != b``, in
    either order.
    """
    lo, hi = min(a, b), max(a, b)
    margin = 0.1 * (hi - lo)
    t = 0.5 * (a + b)
    d1 = ga + gb - 3.0 * (fa - fb) / (a - b)
    disc = d1 * d1 - ga * gb
    if disc >= 0.0:
        d2 = math.copysign(math.sqrt(disc), b - a)
        denominator = gb - ga + 2.0 * d2
        if denominator != 0.0:
            t = b - (b - a) * (gb + d2 - d1) / denominator
    if not np.isfinite(t):
        t = 0.5 * (a + b)
    return min(max(t, lo + margin), hi - margin)


class _Trail(NamedTuple):
    """The search so far: the probes made, the last step probed, and the probed point of
    lowest change with sufficient decrease (None: none yet)."""

    evaluations: int
    last: float | None
    best: _Point | None


def _probe(probe, t, trail, c1, slope):
    """Probe ``t``: ``(point, force norm, trail with it)``."""
    change, g, force_norm = probe(t)
    point = _Point(t, change, g)
    best = trail.best
    if change <= -c1 * t * slope and (best is None or change < best.change):
        best = point
    return point, force_norm, _Trail(trail.evaluations + 1, t, best)


def strong_wolfe(probe, slope, *, c1, c2, t_max, max_evaluations, noise, initial_norm):
    r"""A step ``t`` along a descent direction for the strong Wolfe conditions.

    With ``phi(t)`` the function along the line (``phi(0)`` its value at the
    start) and ``slope = -phi'(0) > 0``, looks for ``t`` with

    .. math:: \phi(t) - \phi(0) \le -c_1\,t\,\text{slope}, \qquad
              |\phi'(t)| \le c_2\,\text{slope}

    (Nocedal and Wright, Algorithms 3.5 and 3.6; module docstring): ``t = 1``
    first, then doubled (``min(2 t, t_max)``) while the change meets
    sufficient decrease, keeps falling and the slope stays negative and
    steep; a step that fails sufficient decrease, or does not lower the
    change below the previous step's, or where the slope is no longer
    negative, brackets a minimiser, and the bracket is zoomed on by
    :func:`cubic_minimiser`.  Pure: its only side effects are the calls to
    ``probe``.

    Parameters
    ----------
    probe : callable
        ``probe(t) -> (change, g, force_norm)``: ``phi(t) - phi(0)``, the
        slope ``phi'(t)`` and the norm of the force at the step ``t`` (only
        compared with ``initial_norm``, below the noise floor).  Called at
        most ``max_evaluations`` times, with ``0 < t <= t_max`` (``t = 0``
        only once a bracket has shrunk below the smallest float).
    slope : float
        ``-phi'(0)``, positive.
    c1, c2 : float
        Sufficient decrease and curvature parameters, ``0 < c1 < c2 < 1``.
    t_max : float
        The longest step, at least 1.
    max_evaluations : int
        The budget of probes.
    noise : float
        The noise floor of the change: at a step with ``t * slope <= noise``
        the search stops, the step accepted if its force norm is below
        ``initial_norm``.
    initial_norm : float
        The force norm at ``t = 0``.

    Returns
    -------
    LineSearch
        ``(t, last, evaluations, status)``: the step (None if none), the last
        step probed, the probes made and why the search stopped:
        :data:`WOLFE` (the strong Wolfe conditions hold at ``t``),
        :data:`LONGEST` (``t = t_max``, sufficient decrease met, the slope
        still steeply negative), :data:`NOISE` (below the noise floor, a
        lower force norm), :data:`ARMIJO` (the search ended without a step,
        and ``t`` is the probed step with the lowest change among those with
        sufficient decrease); without a step, :data:`BUDGET` (the probes
        spent), :data:`NOT_FINITE` (a change not finite), :data:`STALLED`
        (below the noise floor, the force norm not lower) or :data:`COLLAPSED`
        (the bracket's ends the same step: no interval left to zoom on, and
        the cubic through them would divide by zero).
    """
    if not slope > 0.0:
        raise ValueError(f"strong_wolfe needs a descent direction, slope > 0; got {slope}")
    if not t_max >= 1.0:
        raise ValueError(f"strong_wolfe needs t_max >= 1 (t = 1 is tried first); got {t_max}")
    trail = _Trail(0, None, None)
    found, status = None, BUDGET
    bracket = None                   # (lo, hi): lo the lower change (t = 0 or sufficient decrease)
    previous = _Point(0.0, 0.0, -slope)
    t = 1.0
    # Algorithm 3.5: t = 1, 2, 4, ... up to t_max, until a step is found or a bracket
    while trail.evaluations < max_evaluations:
        point, force_norm, trail = _probe(probe, t, trail, c1, slope)
        change, g = point.change, point.g
        if not np.isfinite(change):
            status = NOT_FINITE
            break
        if t * slope <= noise:                   # below the rounding of the change
            if force_norm < initial_norm:
                found, status = t, NOISE
            else:
                status = STALLED
            break
        if change > -c1 * t * slope or (previous.t > 0.0 and change >= previous.change):
            bracket = (previous, point)
            break
        if abs(g) <= c2 * slope:
            found, status = t, WOLFE
            break
        if g >= 0.0:
            bracket = (point, previous)
            break
        if t >= t_max:
            found, status = t, LONGEST
            break
        previous = point
        t = min(2.0 * t, t_max)
    # Algorithm 3.6: zoom on the bracket (lo the lower end in change, hi on the far side)
    if bracket is not None:
        lo, hi = bracket
        while trail.evaluations < max_evaluations:
            if lo.t == hi.t:                     # rounding left no interval (t_max = 1 + ulp)
                status = COLLAPSED
                break
            t = cubic_minimiser(lo.t, lo.change, lo.g, hi.t, hi.change, hi.g)
            point, _, trail = _probe(probe, t, trail, c1, slope)
            change, g = point.change, point.g
            if not np.isfinite(change):
                status = NOT_FINITE
                break
            if change > -c1 * t * slope or change >= lo.change:
                hi = point
            else:
                if abs(g) <= c2 * slope:
                    found, status = t, WOLFE
                    break
                if g * (hi.t - lo.t) >= 0.0:
                    hi = lo
                lo = point
    if found is None and trail.best is not None:
        found, status = trail.best.t, ARMIJO     # sufficient decrease, curvature not met
    return LineSearch(found, trail.last, trail.evaluations, status)

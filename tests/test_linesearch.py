"""The strong Wolfe line search (ase_granular.optimize.linesearch) alone, on analytic
functions of one variable: the Newton step, the zoom, the doubling, the budget, the noise
floor, the conditions at every step it accepts; the safeguarded cubic minimiser."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ase_granular.optimize.linesearch import (ACCEPTED, ARMIJO, BUDGET, COLLAPSED, LONGEST,
                                              NOISE, NOT_FINITE, STALLED, WOLFE,
                                              cubic_minimiser, strong_wolfe)

C1, C2 = 1e-4, 0.5


class Line:
    """``phi`` along a line as a probe: ``probe(t) -> (phi(t) - phi(0), phi'(t), norm(t))``
    (``norm`` by default ``|phi'|``), with the steps probed, in order, in ``ts``."""

    def __init__(self, phi, dphi, norm=None):
        self.phi, self.dphi = phi, dphi
        self.norm = norm if norm is not None else (lambda t: abs(dphi(t)))
        self.ts = []

    def __call__(self, t):
        self.ts.append(t)
        return self.change(t), self.dphi(t), self.norm(t)

    def change(self, t):
        return self.phi(t) - self.phi(0.0)

    @property
    def slope(self):
        return -self.dphi(0.0)

    def armijo(self, t, c1=C1):
        return self.change(t) <= -c1 * t * self.slope


def search(line, *, c1=C1, c2=C2, t_max=1.0, max_evaluations=12, noise=0.0,
           initial_norm=math.inf):
    return strong_wolfe(line, line.slope, c1=c1, c2=c2, t_max=t_max,
                        max_evaluations=max_evaluations, noise=noise, initial_norm=initial_norm)


def quartic():
    """``-t + t**4``: t = 1 fails sufficient decrease (the change is 0)."""
    return Line(lambda t: -t + t ** 4, lambda t: -1.0 + 4.0 * t ** 3)


# ------------------------------------------------------------------ the search
@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e5])
def test_quadratic_takes_the_newton_step_at_once(scale):
    """On a quadratic whose minimiser is t = 1 (an exact Newton direction) the first
    probe is accepted: one evaluation, slope exactly 0 there."""
    line = Line(lambda t: scale * (-t + 0.5 * t * t), lambda t: scale * (t - 1.0))
    result = search(line, t_max=8.0)
    assert result == (1.0, 1.0, 1, WOLFE)
    assert line.ts == [1.0]


def test_zoom_on_a_quartic_meets_the_strong_wolfe_conditions():
    """t = 1 fails sufficient decrease, the bracket (0, 1) is zoomed on, first at the
    cubic minimiser through both ends, until the slope is within c2."""
    line = quartic()
    c2 = 0.01
    result = search(line, c2=c2)
    assert result.status == WOLFE and result.t == result.last == line.ts[-1]
    assert line.ts[0] == 1.0 and len(line.ts) >= 3 and result.evaluations == len(line.ts)
    assert line.ts[1] == cubic_minimiser(0.0, 0.0, -1.0, 1.0, 0.0, 3.0)
    assert line.armijo(result.t) and abs(line.dphi(result.t)) <= c2
    assert result.t == pytest.approx(0.25 ** (1 / 3), rel=1e-2)
    assert all(0.0 < t < 1.0 for t in line.ts[1:])


def test_a_positive_slope_past_the_minimiser_zooms_back():
    """Minimiser at 1.8: t = 1 is too short (slope steep), t = 2 still lowers the
    energy but the slope is positive; the bracket (2, 1) zooms onto 1.8 (a quadratic:
    the cubic through the ends is exact)."""
    line = Line(lambda t: -t + t * t / 3.6, lambda t: -1.0 + t / 1.8)
    result = search(line, c2=0.1, t_max=10.0)
    assert line.ts[:2] == [1.0, 2.0] and len(line.ts) == 3
    assert result.status == WOLFE and result.t == pytest.approx(1.8, rel=1e-12)


def test_the_zoom_keeps_the_lower_end():
    """Bracketed by t = 2 (lower, slope positive) and t = 1: a flat point inside with a
    change between theirs is not taken (the zoom's low end is t = 2); the next one,
    lower and flat, is."""
    ts = []
    t3 = cubic_minimiser(2.0, -3.0, 1.0, 1.0, -1.0, -1.0)
    table = {1.0: (-1.0, -1.0), 2.0: (-3.0, 1.0), t3: (-2.0, 0.0)}

    def probe(t):
        ts.append(t)
        change, g = table.get(t, (-3.5, 0.0))
        return change, g, 1.0

    result = strong_wolfe(probe, 1.0, c1=C1, c2=C2, t_max=4.0, max_evaluations=12,
                          noise=0.0, initial_norm=1.0)
    assert ts[:3] == [1.0, 2.0, t3] and len(ts) == 4 and t3 < ts[3] < 2.0
    assert result == (ts[3], ts[3], 4, WOLFE)


def test_doubles_towards_a_far_minimiser():
    """Minimiser at 7: t = 1, 2, 4 meet sufficient decrease with a steep slope, t = 8
    meets the curvature condition."""
    line = Line(lambda t: -t + t * t / 14.0, lambda t: -1.0 + t / 7.0)
    result = search(line, c2=0.2, t_max=100.0)
    assert line.ts == [1.0, 2.0, 4.0, 8.0]
    assert result == (8.0, 8.0, 4, WOLFE)


def test_a_step_that_does_not_lower_the_energy_further_brackets():
    """t = 2 has the change of t = 1 (and slope 0): not taken, but the bracket (1, 2)
    zoomed on; no lower change there, and the budget spent, the step is t = 1."""
    line = Line(lambda t: -min(t, 1.0), lambda t: -1.0 if t <= 1.0 else 0.0)
    result = search(line, t_max=4.0)
    assert line.ts[:2] == [1.0, 2.0] and all(1.0 < t < 2.0 for t in line.ts[2:])
    assert result == (1.0, line.ts[-1], 12, ARMIJO)


def test_doubles_up_to_t_max_and_takes_it():
    """A line without a minimiser: t doubles and stops at t_max, accepted with
    sufficient decrease (the curvature condition cannot hold)."""
    line = Line(lambda t: -t, lambda t: -1.0)
    result = search(line, t_max=5.0)
    assert line.ts == [1.0, 2.0, 4.0, 5.0]
    assert result == (5.0, 5.0, 4, LONGEST)


def test_budget_spent_while_doubling_takes_the_lowest_armijo_point():
    line = Line(lambda t: -t, lambda t: -1.0)
    result = search(line, t_max=1e6, max_evaluations=3)
    assert line.ts == [1.0, 2.0, 4.0]
    assert result == (4.0, 4.0, 3, ARMIJO)


def test_budget_spent_in_the_zoom_takes_the_lowest_armijo_point():
    """With a curvature condition too tight to meet in 4 probes, the step is the probed
    one of lowest change with sufficient decrease (not necessarily the last)."""
    line = quartic()
    result = search(line, c2=1e-12, max_evaluations=4)
    assert result.status == ARMIJO and result.evaluations == 4 and len(line.ts) == 4
    assert result.last == line.ts[-1]
    armijo = [t for t in line.ts if line.armijo(t)]
    assert armijo and result.t == min(armijo, key=line.change)


def test_budget_spent_without_sufficient_decrease_finds_nothing():
    line = quartic()
    assert search(line, max_evaluations=1) == (None, 1.0, 1, BUDGET)
    assert line.ts == [1.0]
    line = quartic()
    assert search(line, max_evaluations=0) == (None, None, 0, BUDGET)
    assert line.ts == []


def test_a_change_not_finite_stops_the_search():
    """Not finite at the first probe: nothing; not finite later: the earlier point with
    sufficient decrease."""
    line = Line(lambda t: math.nan if t > 0.0 else 0.0, lambda t: -1.0)
    assert search(line, t_max=4.0) == (None, 1.0, 1, NOT_FINITE)
    line = Line(lambda t: -t if t < 1.5 else math.nan, lambda t: -1.0)
    assert search(line, t_max=4.0) == (1.0, 2.0, 2, ARMIJO)
    assert line.ts == [1.0, 2.0]


def test_a_bracket_shrunk_to_a_point_ends_the_zoom():
    """t_max one rounding step above 1 brackets (1, t_max); its safeguarded cubic
    minimiser rounds onto 1, and the bracket's ends are then the same step: the zoom
    stops (it divided by zero), with the point of sufficient decrease."""
    line = Line(lambda t: -min(t, 1.0), lambda t: -1.0 if t <= 1.0 else 0.0)
    result = search(line, t_max=math.nextafter(1.0, 2.0))
    assert line.ts == [1.0, math.nextafter(1.0, 2.0), 1.0]
    assert result == (1.0, 1.0, 3, ARMIJO)


def test_a_bracket_shrunk_below_the_smallest_float_ends_the_search():
    """No probe ever meets sufficient decrease: the bracket (0, t) shrinks tenfold per
    probe, through the subnormals down to t = 0, and the search ends there, stepless."""
    ts = []

    def probe(t):
        ts.append(t)
        return 1.0, 1.0, 1.0

    result = strong_wolfe(probe, 1.0, c1=C1, c2=C2, t_max=1.0, max_evaluations=10_000,
                          noise=0.0, initial_norm=1.0)
    assert result == (None, 0.0, len(ts), COLLAPSED)
    assert 300 < len(ts) < 10_000 and ts[-1] == 0.0 and ts[-2] == 5e-324
    assert all(b < a for a, b in zip(ts, ts[1:]))


@pytest.mark.parametrize("norm, expected", [
    (0.5, (1.0, 1.0, 1, NOISE)),        # a lower force norm: accepted, the energy rose
    (2.0, (None, 1.0, 1, STALLED)),     # not lower, no sufficient decrease: nothing
])
def test_below_the_noise_floor_the_force_norm_decides(norm, expected):
    """``t * slope <= noise``: the change (here a rise) is within rounding and the step
    is accepted if it lowers the force norm."""
    line = Line(lambda t: 1e-3 * t, lambda t: -1.0, norm=lambda t: norm if t > 0.0 else 1.0)
    assert search(line, t_max=4.0, noise=1.0, initial_norm=1.0) == expected
    assert line.ts == [1.0]


def test_below_the_noise_floor_sufficient_decrease_still_counts():
    """The force norm not lower, but the change meets sufficient decrease: that point."""
    line = Line(lambda t: -t, lambda t: -1.0, norm=lambda t: 1.0)
    assert search(line, t_max=4.0, noise=1.0, initial_norm=1.0) == (1.0, 1.0, 1, ARMIJO)


def test_above_the_noise_floor_the_energy_decides():
    line = Line(lambda t: -t + 0.5 * t * t, lambda t: t - 1.0, norm=lambda t: 10.0)
    assert search(line, noise=0.999, initial_norm=1.0) == (1.0, 1.0, 1, WOLFE)


@pytest.mark.parametrize("slope, t_max", [(0.0, 1.0), (-1.0, 1.0), (math.nan, 1.0),
                                          (1.0, 0.5), (1.0, math.nan)])
def test_refuses_an_ascent_direction_and_a_short_t_max(slope, t_max):
    with pytest.raises(ValueError):
        strong_wolfe(lambda t: (0.0, 0.0, 0.0), slope, c1=C1, c2=C2, t_max=t_max,
                     max_evaluations=12, noise=0.0, initial_norm=1.0)


@st.composite
def lines(draw):
    """Piecewise smooth lines: ``s (-t + a t^2 + b t^4)`` plus a contact closing at
    ``t_c`` (``k/2 (t - t_c)^2`` beyond it), with the search's parameters."""
    s = draw(st.floats(1e-3, 1e3))
    a = draw(st.floats(-2.0, 2.0))
    b = draw(st.floats(0.0, 2.0))
    k = draw(st.floats(0.0, 100.0))
    tc = draw(st.floats(0.0, 20.0))

    def phi(t):
        return s * (-t + a * t * t + b * t ** 4) + 0.5 * k * max(0.0, t - tc) ** 2

    def dphi(t):
        return s * (-1.0 + 2.0 * a * t + 4.0 * b * t ** 3) + k * max(0.0, t - tc)

    c1 = draw(st.floats(1e-5, 0.4))
    c2 = draw(st.floats(c1 + 0.05, 0.99))
    options = dict(c1=c1, c2=c2, t_max=draw(st.floats(1.0, 64.0)),
                   max_evaluations=draw(st.integers(0, 20)),
                   noise=draw(st.sampled_from([0.0, 0.0, 0.5, 2.0])) * s, initial_norm=s)
    return Line(phi, dphi), options


@settings(max_examples=400, deadline=None)
@given(lines())
def test_every_accepted_step_meets_its_conditions(drawn):
    """Whatever the line: t = 1 first, every probe in (0, t_max] within the budget; a
    step other than a noise step meets sufficient decrease with the lowest change of all
    probes that do, a Wolfe step the curvature condition too; a noise step is below the
    floor with a lower force norm; and no step only if no probe had sufficient decrease."""
    line, options = drawn
    c1, c2, t_max = options["c1"], options["c2"], options["t_max"]
    slope = line.slope
    result = search(line, **options)
    ts = line.ts
    assert result.evaluations == len(ts) <= options["max_evaluations"]
    assert result.last == (ts[-1] if ts else None)
    assert not ts or ts[0] == 1.0
    assert all(0.0 < t <= t_max for t in ts)
    assert (result.t is not None) == (result.status in ACCEPTED)
    armijo = [t for t in ts if line.armijo(t, c1)]
    if result.t is None:
        assert not armijo
        if result.status == BUDGET:
            assert len(ts) == options["max_evaluations"]
        return
    t = result.t
    assert t in ts
    change, g = line.change(t), line.dphi(t)
    if result.status == NOISE:
        assert t * slope <= options["noise"] and line.norm(t) < options["initial_norm"]
        return
    # the zoom's invariant: its low end is the lowest change with sufficient decrease
    assert change <= -c1 * t * slope and change == min(line.change(u) for u in armijo)
    if result.status == WOLFE:
        assert abs(g) <= c2 * slope
    elif result.status == LONGEST:
        assert t == t_max


# ------------------------------------------------------------------ the cubic minimiser
def cubic(c, m, M):
    """A cubic with ``f' = 3 c (t - m)(t - M)``: for ``c > 0`` and ``m < M`` its local
    minimiser is ``M``; ``(f, f')``."""
    return (lambda t: c * (t ** 3 - 1.5 * (m + M) * t * t + 3.0 * m * M * t),
            lambda t: 3.0 * c * (t - m) * (t - M))


@pytest.mark.parametrize("a, b", [(0.0, 3.0), (3.0, 0.0)])
def test_cubic_minimiser_is_exact_on_a_cubic(a, b):
    f, df = cubic(1.0 / 3.0, -1.0, 1.0)        # t^3 / 3 - t
    assert cubic_minimiser(a, f(a), df(a), b, f(b), df(b)) == pytest.approx(1.0, rel=1e-14)


@settings(max_examples=300, deadline=None)
@given(st.floats(0.01, 100.0), st.floats(-10.0, 10.0), st.floats(0.01, 10.0),
       st.floats(0.1, 0.9), st.floats(0.1, 10.0), st.booleans())
def test_cubic_minimiser_recovers_any_cubic_s_minimiser(c, M, length, where, gap, reverse):
    """The interval ``[a, b]`` holds the minimiser ``M`` inside the safeguard (the other
    stationary point left of ``a``)."""
    a = M - where * length
    b = a + length
    f, df = cubic(c, a - gap, M)
    lo, hi = (b, a) if reverse else (a, b)
    t = cubic_minimiser(lo, f(lo), df(lo), hi, f(hi), df(hi))
    assert abs(t - M) <= 1e-8 * (length + abs(M))


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(1e-6, 1e3), st.floats(-1e6, 1e6),
       st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.booleans())
def test_cubic_minimiser_stays_inside_the_safeguard(a, length, fa, ga, fb, gb, reverse):
    b = a + length
    if reverse:
        a, b, fa, ga, fb, gb = b, a, fb, gb, fa, ga
    t = cubic_minimiser(a, fa, ga, b, fb, gb)
    lo, hi = min(a, b), max(a, b)
    margin = 0.1 * (hi - lo)
    assert lo + margin <= t <= hi - margin


def test_cubic_minimiser_clamps_to_the_margin_and_falls_back_to_the_midpoint():
    f, df = cubic(1.0 / 3.0, -1.0, 1.0)        # minimiser 1, near the left end
    assert cubic_minimiser(0.95, f(0.95), df(0.95), 5.0, f(5.0), df(5.0)) == \
        0.95 + 0.1 * (5.0 - 0.95)
    # no real minimiser (d1 = 0, g_a g_b = 1 > 0): the midpoint
    assert cubic_minimiser(0.0, 0.0, 1.0, 1.0, 2.0 / 3.0, 1.0) == 0.5
    # not finite (a slope overflows): the midpoint
    assert cubic_minimiser(0.0, 0.0, -1.0, 1.0, 0.0, np.inf) == 0.5

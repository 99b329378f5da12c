"""Double-double pair separations and overlaps (ase_granular.extended) against exact references.

The references are independent of the package: Python's exact rationals
(``fractions.Fraction``) for the error-free transformations and the
double-word sums and products, and mpmath at 50 digits for the overlaps and
for energy, forces and stress over every pair and every image (an ordered
sum, no neighbour list, no lattice reduction).  The test packings have
overlaps of 1e-10 to 1e-13 of a diameter, where the plain double kernels
are wrong by about ``eps L / delta``; the double-double ones must be within
a few eps of the force scale.
"""
from fractions import Fraction

import mpmath
import numpy as np
import pytest
from ase import Atoms
from hypothesis import given, settings
from hypothesis import strategies as st

from ase_granular import GranularCalculator
from ase_granular import extended as X
from ase_granular.kernels import pair_geometry

U = 2.0 ** -53
EPS = 2.0 ** -52
mpmath.mp.dps = 50


def F(x):
    return Fraction(float(x))


# ------------------------------------------------------------------ the EFTs
finite = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False)
# two_prod (Dekker's split) is exact while neither the split overflows nor the error
# term underflows
magnitude = st.floats(min_value=2.0 ** -450, max_value=2.0 ** 450)
factor = st.builds(lambda m, s: m if s else -m, magnitude, st.booleans())


@settings(max_examples=400, deadline=None)
@given(finite, finite)
def test_two_sum_is_exact(a, b):
    s, e = X.two_sum(a, b)
    assert s == a + b
    assert F(s) + F(e) == F(a) + F(b)


@settings(max_examples=400, deadline=None)
@given(finite, finite)
def test_fast_two_sum_is_exact_for_the_larger_first(a, b):
    if abs(a) < abs(b):
        a, b = b, a
    s, e = X.fast_two_sum(a, b)
    assert s == a + b
    assert F(s) + F(e) == F(a) + F(b)


@settings(max_examples=400, deadline=None)
@given(factor, factor)
def test_two_prod_is_exact(a, b):
    p, e = X.two_prod(a, b)
    assert p == a * b
    assert F(p) + F(e) == F(a) * F(b)


def _double_word(hi, t):
    """A normalised double-word ``hi + lo`` with ``lo = t ulp(hi) / 2``."""
    return X.normalised(hi, t * 0.5 * float(np.spacing(abs(hi))))


word = st.builds(lambda h, s, t: _double_word(h if s else -h, t),
                 st.floats(min_value=1e-100, max_value=1e100), st.booleans(),
                 st.floats(min_value=-1.0, max_value=1.0))


def _relative(got, exact):
    return abs(F(got[0]) + F(got[1]) - exact) / abs(exact) if exact else abs(F(got[0]))


@settings(max_examples=400, deadline=None)
@given(word, word)
def test_double_word_sum_and_difference_within_3u2(a, b):
    exact = F(a[0]) + F(a[1]) + F(b[0]) + F(b[1])
    assert _relative(X.dd_add(*a, *b), exact) <= 3 * Fraction(U) ** 2
    exact = F(a[0]) + F(a[1]) - F(b[0]) - F(b[1])
    assert _relative(X.dd_sub(*a, *b), exact) <= 3 * Fraction(U) ** 2


@settings(max_examples=400, deadline=None)
@given(word, word)
def test_sloppy_sum_within_3u2_of_the_operands(a, b):
    got = X.sloppy_add(*a, *b)
    exact = F(a[0]) + F(a[1]) + F(b[0]) + F(b[1])
    size = abs(F(a[0]) + F(a[1])) + abs(F(b[0]) + F(b[1]))
    assert abs(F(got[0]) + F(got[1]) - exact) <= 3 * Fraction(U) ** 2 * size
    assert abs(got[1]) <= 0.5 * np.spacing(abs(got[0]))       # normalised


@settings(max_examples=400, deadline=None)
@given(factor)
def test_two_square_is_exact(a):
    p, e = X.two_square(a)
    assert p == a * a
    assert F(p) + F(e) == F(a) * F(a)


@settings(max_examples=400, deadline=None)
@given(word)
def test_double_word_square_within_3u2(a):
    if not 1e-150 < a[0] * a[0] < 1e150:
        return
    exact = (F(a[0]) + F(a[1])) ** 2
    assert _relative(X.dd_square(*a), exact) <= 3 * Fraction(U) ** 2


def test_double_word_sum_under_total_cancellation():
    """Nearly equal words: the sum of the low parts is all that is left, and it is exact."""
    a = X.normalised(1.0, 3e-17)
    b = X.normalised(-1.0, 1e-17)
    got = X.dd_add(*a, *b)
    assert F(got[0]) + F(got[1]) == F(a[0]) + F(a[1]) + F(b[0]) + F(b[1])


@settings(max_examples=400, deadline=None)
@given(word, word)
def test_double_word_product_within_7u2(a, b):
    if not 1e-150 < abs(a[0] * b[0]) < 1e150:
        return                          # the bound assumes no underflow of the error terms
    exact = (F(a[0]) + F(a[1])) * (F(b[0]) + F(b[1]))
    assert _relative(X.dd_mul(*a, *b), exact) <= 7 * Fraction(U) ** 2


def test_normalised_pairs_are_double_words():
    rng = np.random.default_rng(3)
    hi = rng.normal(scale=30.0, size=1000)
    lo = rng.normal(scale=1e-3, size=1000)
    s, e = X.normalised(hi, lo)
    assert all(F(a) + F(b) == F(c) + F(d) for a, b, c, d in zip(s, e, hi, lo))
    assert np.all(np.abs(e) <= 0.5 * np.spacing(np.abs(s)))


# ------------------------------------------------------------------ the overlap of one pair
def _mp(x):
    return mpmath.mpf(float(x))


def _split(value):
    """An mpmath number as a double-word ``(hi, lo)``."""
    hi = float(value)
    return hi, float(value - _mp(hi))


def _pair_case(rng, rel_delta, size=50.0):
    """Disc i anywhere within a few cells, j at ``sigma (1 - rel_delta)`` from it through
    image ``n``; positions as double-words.  Returns the inputs, the exact overlap of the
    rounded inputs and the largest coordinate."""
    tilt = rng.uniform(-0.5, 0.5)
    H = np.array([[size, 0.0], [tilt * size, size * rng.uniform(0.8, 1.2)]])
    theta = rng.uniform(0, 2 * np.pi)
    H = H @ np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
    ri, rj = rng.uniform(0.3, 0.7, size=2)
    sigma = _mp(ri) + _mp(rj)
    xi = [_split(_mp(v) + _mp(w)) for v, w in
          zip(rng.uniform(-3, 3, size=2) @ H, rng.normal(size=2) * 1e-15 * size)]
    n = rng.integers(-2, 3, size=2)
    phi = rng.uniform(0, 2 * np.pi)
    r = sigma * (1 - _mp(rel_delta) * _mp(rng.uniform(0.5, 1.5)))
    shift = [n[0] * _mp(H[0, c]) + n[1] * _mp(H[1, c]) for c in range(2)]
    target = [xi[0][0] + _mp(xi[0][1]) + r * mpmath.cos(phi) - shift[0],
              xi[1][0] + _mp(xi[1][1]) + r * mpmath.sin(phi) - shift[1]]
    xj = [_split(t) for t in target]
    D = [_mp(xj[c][0]) + _mp(xj[c][1]) - _mp(xi[c][0]) - _mp(xi[c][1]) + shift[c]
         for c in range(2)]
    exact = sigma - mpmath.sqrt(D[0] ** 2 + D[1] ** 2)
    big = max(abs(float(v)) for v in
              [xi[0][0], xi[1][0], xj[0][0], xj[1][0], shift[0], shift[1]])
    return (np.array([xi[0][0], xi[1][0]]), np.array([xi[0][1], xi[1][1]]),
            np.array([xj[0][0], xj[1][0]]), np.array([xj[0][1], xj[1][1]]),
            n.astype(float), H, ri, rj), exact, big


def _plain_overlap(xi, xj, n, H, ri, rj):
    """The plain kernels' overlap: the pair vector and the overlap in double."""
    D = xj - xi + n[0] * H[0] + n[1] * H[1]
    return pair_geometry(D[0], D[1], ri + rj)[1]


@pytest.mark.parametrize("rel_delta", [1e-10, 1e-11, 1e-12, 1e-13, 1e-14])
def test_overlap_to_a_few_ulps_of_itself(rel_delta):
    """``(sigma^2 - |D|^2) / (sigma + |D|)`` in double-double: within ``5 u delta + 16 u^2 L``
    of the exact overlap (``docs/theory.md``, "Positions in double-double"), where the double
    overlap is off by about ``u L``, that is ``u L / delta`` of itself."""
    rng = np.random.default_rng(int(-np.log10(rel_delta)))
    worst_dd = worst_plain = 0.0
    for _ in range(200):
        args, exact, big = _pair_case(rng, rel_delta)
        xi, xi_lo, xj, xj_lo, n, H, ri, rj = args
        d, delta = X.overlap(xi, xi_lo, xj, xj_lo, n, H, ri, rj, np.zeros((2, 2)))
        assert 0 < exact
        err = abs(_mp(delta) - exact)
        assert err <= 5 * U * abs(exact) + 16 * U * U * big
        worst_dd = max(worst_dd, float(err / exact))
        plain = _plain_overlap(xi, xj, n, H, ri, rj)
        worst_plain = max(worst_plain, float(abs(_mp(plain) - exact) / exact))
    assert worst_dd <= 5 * U
    # the case the module is for: the double overlap is wrong by about eps L / delta
    assert worst_plain > 1e-3 * EPS * 50.0 / rel_delta


# ------------------------------------------------------------------ packings
def _packing(n1, n2, rel_delta, seed, tilt=0.3, rotate=False, lz=1.0):
    """A disordered packing with overlaps about ``rel_delta`` of a diameter, positions as
    double-words.  Centres on a jittered grid in a tilted cell (some unwrapped by lattice
    vectors), radii set one disc after another (the next one the nearest to those placed)
    to touch the nearest placed disc (every image) with an overlap of
    ``(0.5..1.5) rel_delta``: a tree of contacts with non-zero net forces.
    Returns the Atoms (radius and positions_lo set)."""
    rng = np.random.default_rng(seed)
    n = n1 * n2
    H = np.array([[float(n1), 0.0], [tilt * n1, float(n2) * rng.uniform(0.95, 1.05)]])
    if rotate:
        t = rng.uniform(0, 2 * np.pi)
        H = H @ np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
    images = np.array([i * H[0] + j * H[1] for i in range(-4, 5) for j in range(-4, 5)])
    for _ in range(100):
        a, b = np.meshgrid(np.arange(n1), np.arange(n2), indexing="ij")
        s = np.stack([(a.ravel() + 0.5 + rng.uniform(-0.1, 0.1, n)) / n1,
                      (b.ravel() + 0.5 + rng.uniform(-0.1, 0.1, n)) / n2], axis=1)
        xw = s @ H
        D = xw[:, None, None, :] - xw[None, :, None, :] + images[None, None]
        dist = np.hypot(D[..., 0], D[..., 1])
        dist[np.arange(n), np.arange(n), len(images) // 2] = np.inf   # n = 0 of a disc
        dist = dist.min(axis=2)                                      # the nearest image
        radii = np.zeros(n)
        placed = np.zeros(n, dtype=bool)
        placed[0], radii[0] = True, 0.5
        for _ in range(n - 1):
            # the unplaced disc whose centre is nearest a placed one, touching the nearest
            # placed surface
            near = np.where(placed, np.inf, dist[:, placed].min(axis=1))
            q = int(np.argmin(near))
            radii[q] = (dist[q, placed] - radii[placed]).min() + \
                rel_delta * rng.uniform(0.5, 1.5)
            placed[q] = True
        # some discs unwrapped by a few lattice vectors
        x = xw + (rng.integers(-2, 3, size=(n, 2)) * (rng.random((n, 1)) < 0.3)) @ H
        lo = rng.uniform(-0.5, 0.5, size=(n, 2)) * np.spacing(np.abs(x))
        if radii.min() > 0.15 and radii.max() < 0.85:
            break
    else:                                          # pragma: no cover
        raise AssertionError("no packing with reasonable radii")
    positions = np.zeros((n, 3))
    positions[:, :2] = x
    positions[:, 2] = rng.normal(size=n)          # z is ignored
    cell = np.zeros((3, 3))
    cell[:2, :2] = H
    cell[2, 2] = lz
    atoms = Atoms(numbers=np.zeros(n, dtype=int), positions=positions, cell=cell,
                  pbc=(True, True, False))
    atoms.arrays["radius"] = radii
    full_lo = np.zeros((n, 3))
    full_lo[:, :2] = lo
    full_lo[:, 2] = rng.normal(size=n) * 1e-20
    atoms.arrays["positions_lo"] = full_lo
    return atoms


def reference(atoms, k, alpha, lo=None):
    """Energy, forces, stress, and the scales of their round-off, at 50 digits over every
    ordered pair and image (mpmath; no neighbour list).

    Candidates are found in double on the wrapped positions over images |n| <= 4 (with a
    margin of 1e-6 on the contact distance); each is then evaluated exactly from the
    double-words and the unwrapped positions, in the cell ``H + cell_lo`` (the cell's
    low parts ``atoms.info["cell_lo"]``, if any).  Returns ``(energy, forces (N x 2), stress
    [xx, yy, xy], scales)`` with the scales ``sum phi``, ``max |f|`` and ``sum |D| |f| / V``.
    """
    hi = atoms.positions[:, :2]
    lo = atoms.arrays["positions_lo"][:, :2] if lo is None else lo[:, :2]
    radii = atoms.arrays["radius"]
    cell = atoms.cell.array
    H = cell[:2, :2]
    s = hi @ np.linalg.inv(H)
    m = np.floor(s)
    xw = (s - m) @ H
    n = len(hi)
    xs = [[_mp(hi[q, c]) + _mp(lo[q, c]) for c in range(2)] for q in range(n)]
    cell_lo = np.array(atoms.info.get("cell_lo", np.zeros((3, 3))), dtype=float)
    Hm = [[_mp(H[r, c]) + _mp(cell_lo[r, c]) for c in range(2)] for r in range(2)]
    K = 4
    k_, alpha_ = _mp(k), _mp(alpha)
    energy = mpmath.mpf(0)
    forces = [[mpmath.mpf(0), mpmath.mpf(0)] for _ in range(n)]
    W = [mpmath.mpf(0)] * 3
    fmax = mpmath.mpf(0)
    dfsum = mpmath.mpf(0)
    for i in range(n):
        for j in range(n):
            sigma = radii[i] + radii[j]
            for a in range(-K, K + 1):
                for b in range(-K, K + 1):
                    if i == j and a == 0 and b == 0:
                        continue
                    D0 = xw[j] - xw[i] + a * H[0] + b * H[1]
                    if np.hypot(*D0) >= sigma + 1e-6:
                        continue
                    assert max(abs(a), abs(b)) < K, "the reference's images are too few"
                    t = [a - m[j, 0] + m[i, 0], b - m[j, 1] + m[i, 1]]
                    D = [xs[j][c] - xs[i][c] + t[0] * Hm[0][c] + t[1] * Hm[1][c]
                         for c in range(2)]
                    d = mpmath.sqrt(D[0] ** 2 + D[1] ** 2)
                    delta = _mp(radii[i]) + _mp(radii[j]) - d
                    if delta <= 0:
                        continue
                    energy += k_ * delta ** alpha_ / alpha_ / 2
                    fmag = k_ * delta ** (alpha_ - 1)
                    f = [fmag * D[0] / d, fmag * D[1] / d]      # on j, from i
                    forces[i][0] -= f[0]
                    forces[i][1] -= f[1]
                    W[0] += D[0] * f[0] / 2
                    W[1] += D[1] * f[1] / 2
                    W[2] += D[0] * f[1] / 2
                    fmax = max(fmax, fmag)
                    dfsum += d * fmag / 2
    volume = abs(mpmath.det(mpmath.matrix([[_mp(v) + _mp(w) for v, w in zip(row, row_lo)]
                                           for row, row_lo in zip(cell, cell_lo)])))
    stress = [-w / volume for w in W]
    return energy, forces, stress, (energy, fmax, dfsum / volume)


def _errors(got, ref):
    e, f, s = got
    re, rf, rs, (escale, fscale, sscale) = ref
    n = len(f)
    e_err = float(abs(_mp(e) - re) / escale)
    f_err = max(float(abs(_mp(f[q, c]) - rf[q][c])) for q in range(n) for c in range(2))
    f_err /= float(fscale)
    s_err = max(float(abs(_mp(s[v]) - rs[c])) for c, v in enumerate((0, 1, 5))) / float(sscale)
    return e_err, f_err, s_err


CASES = [  # (n1, n2, rel_delta, seed, tilt, rotate, alpha)
    (4, 4, 1e-10, 1, 0.3, False, 2.0),
    (6, 6, 1e-10, 2, -0.45, False, 2.5),
    (8, 8, 1e-10, 3, 2.3, False, 2.0),       # a tilt past 1/2: the list's box flip
    (8, 6, 1e-10, 4, 0.2, True, 2.5),        # a rotated cell
    (6, 6, 1e-13, 5, 0.1, False, 2.0),
]


def _results(atoms):
    """The calculator's energy, forces and stress of ``atoms``."""
    return atoms.get_potential_energy(), atoms.get_forces(), atoms.get_stress()


def _plain(atoms, **kwargs):
    """The results of ``atoms`` without its low parts, from a calculator of its own."""
    plain = atoms.copy()
    del plain.arrays["positions_lo"]
    plain.calc = GranularCalculator(**kwargs)
    return _results(plain)


@pytest.mark.parametrize("n1, n2, rel_delta, seed, tilt, rotate, alpha", CASES)
def test_packing_to_a_few_eps_of_the_force_scale(n1, n2, rel_delta, seed, tilt, rotate, alpha):
    """Energy, forces and stress of a packing with tiny overlaps against the 50-digit
    reference: within a few eps of their scales (energy: of the sum of pair energies;
    forces: of the largest pair force; stress: of ``sum |D| |f| / V``), where the plain
    kernels are off by about ``eps L / delta``."""
    atoms = _packing(n1, n2, rel_delta, seed, tilt, rotate, lz=1.7)
    before = {name: a.copy() for name, a in atoms.arrays.items()}
    cell = atoms.cell.array.copy()
    atoms.calc = GranularCalculator(k=1.3, alpha=alpha)
    got = _results(atoms)
    ref = reference(atoms, 1.3, alpha)
    assert float(ref[3][1]) > 0
    e_err, f_err, s_err = _errors(got, ref)
    assert e_err <= 4 * EPS and f_err <= 4 * EPS and s_err <= 4 * EPS, (e_err, f_err, s_err)
    # per disc too: the same overlaps, summing to the totals
    energies, stresses = atoms.get_potential_energies(), atoms.calc.get_property("stresses",
                                                                                 atoms)
    assert energies.sum() == pytest.approx(got[0], rel=1e-12)
    assert np.allclose(stresses.sum(axis=0), got[2], rtol=0, atol=1e-12 * abs(got[2]).max())
    plain_err = _errors(_plain(atoms, k=1.3, alpha=alpha), ref)
    # the double kernels cannot resolve these overlaps: their forces are off by far more
    assert plain_err[1] > 1e3 * 4 * EPS, plain_err
    # nothing of the user's changed
    assert all(np.array_equal(before[name], atoms.arrays[name]) for name in before)
    assert set(before) == set(atoms.arrays)
    assert np.array_equal(cell, atoms.cell.array)
    assert np.all(got[1][:, 2] == 0.0)
    assert np.all(got[2][[2, 3, 4]] == 0.0)


def _with_cell_lo(atoms, seed):
    """``atoms`` with random low parts of its in-plane cell, up to half an ulp."""
    rng = np.random.default_rng(seed)
    cell_lo = np.zeros((3, 3))
    H = atoms.cell.array[:2, :2]
    cell_lo[:2, :2] = rng.uniform(-0.5, 0.5, size=(2, 2)) * np.spacing(np.abs(H))
    atoms.info["cell_lo"] = cell_lo
    return atoms


@pytest.mark.parametrize("n1, n2, rel_delta, seed, tilt", [(6, 6, 1e-13, 5, 0.1),
                                                           (8, 8, 1e-12, 3, 2.3)])
def test_the_cells_low_parts_to_a_few_eps_of_the_force_scale(n1, n2, rel_delta, seed, tilt):
    """With the cell's low parts too (``atoms.info["cell_lo"]``), every pair across the
    boundary is formed in the cell ``H + H_lo``: within a few eps of the 50-digit
    reference, where ignoring them (the cell in double) is far off."""
    atoms = _with_cell_lo(_packing(n1, n2, rel_delta, seed, tilt), seed)
    atoms.calc = GranularCalculator()
    got = _results(atoms)
    ref = reference(atoms, 1.0, 2.0)
    e_err, f_err, s_err = _errors(got, ref)
    assert e_err <= 4 * EPS and f_err <= 4 * EPS and s_err <= 4 * EPS, (e_err, f_err, s_err)
    in_double = atoms.copy()
    del in_double.info["cell_lo"]
    in_double.calc = GranularCalculator()
    assert _errors(_results(in_double), ref)[1] > 100 * EPS


def test_zero_cell_low_parts_change_no_bit_and_a_change_of_them_is_seen():
    """``cell_lo = 0`` gives the bits of no cell low parts; a change of the cell's low parts
    alone changes the results, and a copied calculator keeps its own."""
    import copy
    atoms = _packing(6, 6, 1e-12, 16, 0.3)
    atoms.calc = GranularCalculator()
    without = _results(atoms)
    atoms.info["cell_lo"] = np.zeros((3, 3))
    assert list(atoms.calc.check_state(atoms)) == ["cell"]
    assert all(np.array_equal(a, b) for a, b in zip(without, _results(atoms)))
    twin = atoms.copy()
    twin.calc = copy.copy(atoms.calc)
    _with_cell_lo(atoms, 1)
    changed = _results(atoms)
    assert not np.array_equal(changed[1], without[1])
    fresh = atoms.copy()
    fresh.calc = GranularCalculator()
    assert np.array_equal(changed[1], fresh.get_forces())
    assert np.array_equal(twin.get_forces(), without[1])
    atoms.info["cell_lo"] = atoms.info["cell_lo"].copy()      # a new array, the same bits
    assert not atoms.calc.check_state(atoms)
    atoms.info["cell_lo"][0, 0] *= -1.0                       # changed in place
    assert list(atoms.calc.check_state(atoms)) == ["cell"]


def test_zero_low_parts_give_the_plain_kernels_to_round_off():
    """``positions_lo = 0``: the plain kernel's energy, forces and stress, to the plain
    kernel's round-off (a few ulps of the largest coordinate in the pair vectors)."""
    atoms = _packing(8, 8, 1e-2, 7, 0.4)
    atoms.arrays["positions_lo"][:] = 0.0
    atoms.calc = GranularCalculator(alpha=2.5)
    e, f, s = _results(atoms)
    pe, pf, ps = _plain(atoms, alpha=2.5)
    ulp = float(np.spacing(np.abs(atoms.positions[:, :2]).max()))
    assert e == pytest.approx(pe, rel=1e-12)
    fmag = 2e-2 ** 1.5
    assert abs(f - pf).max() <= 16 * ulp * 1.5 * 2e-2 ** 0.5 + 8 * EPS * fmag
    assert abs(s - ps).max() <= 1e-10 * abs(ps).max()
    # and with unwrapped discs whose list was reused
    atoms.positions[:, :2] += 1e-3
    assert np.allclose(atoms.get_forces(), _plain(atoms, alpha=2.5)[1], rtol=0, atol=1e-12)
    assert atoms.calc.neighbour_list.builds == 1


def test_without_low_parts_nothing_changes():
    """The view carries no overlaps and the results are the plain kernels' bits; removing the
    low parts is a change the calculator sees."""
    atoms = _packing(6, 6, 1e-10, 15, 0.2)
    atoms.calc = GranularCalculator()
    dd = _results(atoms)
    assert atoms.calc.pair_view(atoms).overlap_p.shape == (len(atoms.calc.pair_view(atoms).i_p),)
    del atoms.arrays["positions_lo"]
    plain = _results(atoms)
    assert atoms.calc.pair_view(atoms).overlap_p.shape == (0,)
    other = atoms.copy()
    other.calc = GranularCalculator()
    assert all(np.array_equal(a, b) for a, b in zip(plain, _results(other)))
    assert not np.array_equal(dd[1], plain[1])


def test_a_change_of_the_low_parts_alone_is_seen_and_copies_keep_their_own():
    """Moving only the low parts changes the results (never the stale ones); a copied
    calculator answers for its own Atoms' low parts."""
    import copy
    atoms = _packing(6, 6, 1e-12, 16, 0.3)
    atoms.calc = GranularCalculator()
    first = atoms.get_forces()
    twin = atoms.copy()
    twin.calc = copy.copy(atoms.calc)
    atoms.arrays["positions_lo"][:, :2] *= -1.0
    second = atoms.get_forces()
    assert not np.array_equal(first, second)
    ref = atoms.copy()
    ref.calc = GranularCalculator()
    assert np.array_equal(second, ref.get_forces())
    assert np.array_equal(twin.get_forces(), first)
    atoms.arrays["positions_lo"] = atoms.arrays["positions_lo"][:, :]   # a new array, same bits
    assert not atoms.calc.check_state(atoms)


def test_a_list_without_slack_for_the_low_parts_is_rebuilt():
    """A list whose completeness margin is below the low parts' reach (a skin of a few ulps)
    is rebuilt before the overlaps are formed: the same answers as a list with slack."""
    atoms = _packing(6, 6, 1e-10, 8, 0.2)
    atoms.calc = GranularCalculator()
    want = _results(atoms)
    reach = 2.0 * np.abs(atoms.arrays["positions_lo"][:, :2]).max()
    tight = atoms.copy()
    tight.calc = GranularCalculator(skin=0.25 * reach)
    got = _results(tight)
    builds = tight.calc.neighbour_list.builds
    assert builds >= 2                      # the update's list, then the rebuild
    assert tight.calc.neighbour_list.last_margin == tight.calc.neighbour_list.skin
    assert got[0] == pytest.approx(want[0], rel=1e-14)
    assert abs(got[1] - want[1]).max() <= 4 * EPS * abs(want[1]).max()
    assert abs(got[2] - want[2]).max() <= 4 * EPS * abs(want[2]).max()
    # a list with slack is reused: its margin after the move is the one margin() finds
    atoms.positions[:, :2] += 1e-9
    atoms.get_forces()
    nl = atoms.calc.neighbour_list
    assert nl.builds == 1
    assert nl.last_margin == pytest.approx(nl.margin(atoms.positions, atoms.cell.array[:2, :2]),
                                           rel=1e-12)


def test_a_list_without_skin_is_refused():
    atoms = _packing(4, 4, 1e-10, 8, 0.2)
    atoms.calc = GranularCalculator(skin=0.0)
    with pytest.raises(ValueError, match="skin"):
        atoms.get_forces()


def test_an_out_of_plane_cell_gets_the_calculators_stress_convention():
    atoms = _packing(4, 4, 1e-3, 10, 0.3)
    cell = atoms.cell.array.copy()
    cell[0, 2], cell[1, 2] = 0.3, -0.2
    atoms.set_cell(cell)
    atoms.arrays["positions_lo"][:] = 0.0
    atoms.calc = GranularCalculator()
    s = atoms.get_stress()
    plain = _plain(atoms)[2]
    assert np.all(plain[[3, 4]] != 0.0)
    assert abs(s - plain).max() <= 1e-9 * abs(plain).max()


def test_the_hessian_and_contacts_use_the_double_double_overlaps():
    """At overlaps of 1e-13 diameters the Hessian agrees with central differences of the
    double-double forces (steps of 1e-20, moved exactly by add_displacement) and the
    contact network's overlaps with the 50-digit reference: neither is possible in double,
    where a step below eps L does not move a disc at all."""
    from ase_granular.analysis import contact_network
    atoms = _packing(4, 4, 1e-13, 17, 0.3)
    atoms.calc = GranularCalculator()
    network = contact_network(atoms)
    assert len(network.i) > 0 and np.all(network.overlap > 0.0)
    H = atoms.calc.get_hessian(atoms).toarray()
    h = 1e-20
    n = len(atoms)
    numeric = np.zeros((2 * n, 2 * n))
    for q in range(n):
        for c in range(2):
            u = np.zeros((n, 2))
            u[q, c] = h
            probe = atoms.copy()
            probe.calc = GranularCalculator()
            X.add_displacement(probe, u)
            plus = probe.get_forces()[:, :2].ravel()
            X.add_displacement(probe, -2.0 * u)
            minus = probe.get_forces()[:, :2].ravel()
            numeric[:, 2 * q + c] = -(plus - minus) / (2 * h)
    assert abs(H - numeric).max() <= 1e-6 * abs(H).max()
    ref_pairs = _reference_overlaps(atoms)
    for i, j, delta in zip(network.i, network.j, network.overlap):
        want = ref_pairs[(int(i), int(j))]
        assert abs(delta - want) <= 8 * EPS * want + 64 * EPS ** 2 * 10


def _reference_overlaps(atoms):
    """The 50-digit overlap of every contact, keyed by (i, j), i < j, the largest over images."""
    hi = atoms.positions[:, :2]
    lo = atoms.arrays["positions_lo"][:, :2]
    radii = atoms.arrays["radius"]
    H = atoms.cell.array[:2, :2]
    xs = [[_mp(hi[q, c]) + _mp(lo[q, c]) for c in range(2)] for q in range(len(hi))]
    out = {}
    for i in range(len(hi)):
        for j in range(i + 1, len(hi)):
            for a in range(-6, 7):
                for b in range(-6, 7):
                    if np.hypot(*(hi[j] - hi[i] + a * H[0] + b * H[1])) > radii[i] + radii[j] + 0.1:
                        continue
                    D = [xs[j][c] - xs[i][c] + a * _mp(H[0, c]) + b * _mp(H[1, c])
                         for c in range(2)]
                    delta = _mp(radii[i]) + _mp(radii[j]) - mpmath.sqrt(D[0] ** 2 + D[1] ** 2)
                    if delta > 0:
                        out[(i, j)] = max(out.get((i, j), -1.0), float(delta))
    return out


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("change, error, words", [
    (lambda a: a.arrays.__setitem__("positions_lo", np.zeros((len(a), 2))), ValueError,
     "shape"),
    (lambda a: a.arrays["positions_lo"].__setitem__((3, 1), np.nan), ValueError, "NaN"),
    (lambda a: a.arrays["positions_lo"].__setitem__((2, 0), np.inf), ValueError, "NaN"),
    (lambda a: a.arrays["positions_lo"].__setitem__((5, 0), 1e-10), ValueError, "ulp"),
    (lambda a: a.arrays["positions_lo"].__setitem__(
        (6, 1), np.nextafter(0.5 * np.spacing(abs(a.positions[6, 1])), 1.0)), ValueError,
     "ulp"),
    (lambda a: a.arrays.__setitem__("positions_lo", np.full((len(a), 3), "x")), TypeError,
     "numbers"),
])
def test_bad_low_parts_are_refused(change, error, words):
    atoms = _packing(4, 4, 1e-10, 11, 0.3)
    atoms.calc = GranularCalculator()
    want = _results(atoms)
    good = atoms.arrays["positions_lo"].copy()
    change(atoms)
    before = {name: a.copy() for name, a in atoms.arrays.items()}
    with pytest.raises(error, match=words):
        atoms.get_forces()
    assert set(before) == set(atoms.arrays)
    assert all(np.array_equal(before[name], atoms.arrays[name],
                              equal_nan=before[name].dtype.kind == "f") for name in before)
    # nothing was cached from the refusal
    atoms.arrays["positions_lo"] = good
    got = _results(atoms)
    assert got[0] == want[0] and np.array_equal(got[1], want[1])


def _cell_lo_set(r, c, value):
    def change(atoms):
        cell_lo = np.zeros((3, 3))
        cell_lo[r, c] = value(atoms)
        atoms.info["cell_lo"] = cell_lo
    return change


@pytest.mark.parametrize("change, error, words", [
    (lambda a: a.info.__setitem__("cell_lo", np.zeros((2, 2))), ValueError, "3 x 3"),
    (_cell_lo_set(1, 0, lambda a: np.nan), ValueError, "NaN"),
    (_cell_lo_set(0, 0, lambda a: 1e-12), ValueError, "ulp"),
    (_cell_lo_set(1, 1, lambda a: np.nextafter(0.5 * np.spacing(abs(a.cell[1, 1])), 1.0)),
     ValueError, "ulp"),
    (_cell_lo_set(2, 2, lambda a: 1e-20), ValueError, "in-plane"),
    (lambda a: a.info.__setitem__("cell_lo", np.full((3, 3), "x")), TypeError, "numbers"),
    (lambda a: a.arrays.pop("positions_lo"), ValueError, "positions_lo"),
])
def test_bad_cell_low_parts_are_refused(change, error, words):
    atoms = _packing(4, 4, 1e-10, 11, 0.3)
    atoms.calc = GranularCalculator()
    want = _results(atoms)
    good = atoms.arrays["positions_lo"].copy()
    atoms.info["cell_lo"] = np.zeros((3, 3))
    change(atoms)
    info = {key: np.array(value) for key, value in atoms.info.items()}
    with pytest.raises(error, match=words):
        atoms.get_forces()
    assert all(np.array_equal(info[key], atoms.info[key], equal_nan=info[key].dtype.kind == "f")
               for key in info)
    # nothing was cached from the refusal
    atoms.info.pop("cell_lo")
    atoms.arrays["positions_lo"] = good
    got = _results(atoms)
    assert got[0] == want[0] and np.array_equal(got[1], want[1])


def test_a_low_part_of_half_an_ulp_is_accepted_and_z_is_ignored():
    atoms = _packing(4, 4, 1e-10, 12, 0.3)
    atoms.calc = GranularCalculator()
    lo = atoms.arrays["positions_lo"]
    lo[0, :2] = 0.5 * np.spacing(np.abs(atoms.positions[0, :2]))
    e, f, s = _results(atoms)
    lo[:, 2] = 1e3
    assert np.array_equal(atoms.get_forces(), f)
    assert np.isfinite(e) and np.all(np.isfinite(f)) and np.all(np.isfinite(s))


def test_positions_are_checked_by_the_calculator():
    atoms = _packing(4, 4, 1e-10, 13, 0.3)
    atoms.calc = GranularCalculator()
    atoms.positions[2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        atoms.get_forces()


def _assert_deformed_exactly(rows, strain):
    """Each ``(old_hi, old_lo, new_hi, new_lo)`` (rows of coordinates) is ``x + x strain``
    of the old rows within ``8 u^2`` of the coordinates (exact rationals), normalised."""
    from fractions import Fraction as Fr
    for old_hi, old_lo, new_hi, new_lo in rows:
        for q in range(len(old_hi)):
            x = [Fr(old_hi[q, c]) + Fr(old_lo[q, c]) for c in range(2)]
            for c in range(2):
                exact = x[c] + x[0] * Fr(strain[0, c]) + x[1] * Fr(strain[1, c])
                got = Fr(new_hi[q, c]) + Fr(new_lo[q, c])
                assert abs(got - exact) <= 8 * Fr(U) ** 2 * max(abs(x[0]), abs(x[1]))
                assert abs(new_lo[q, c]) <= 0.5 * np.spacing(abs(new_hi[q, c]))


def test_moves_in_double_double_are_exact():
    """add_displacement and deform: the sums and products of both parts, exact to the
    double-double rounding, normalised; deform moves the cell's two parts too."""
    from fractions import Fraction as Fr
    atoms = _packing(4, 4, 1e-10, 18, 0.3)
    hi0 = atoms.positions.copy()
    lo0 = atoms.arrays["positions_lo"].copy()
    rng = np.random.default_rng(0)
    u = rng.normal(size=(len(atoms), 2)) * 1e-20
    X.add_displacement(atoms, u)
    hi, lo = atoms.positions.copy(), atoms.arrays["positions_lo"].copy()
    for q in range(len(atoms)):
        for c in range(2):
            exact = Fr(hi0[q, c]) + Fr(lo0[q, c]) + Fr(u[q, c])
            assert abs(Fr(hi[q, c]) + Fr(lo[q, c]) - exact) <= Fr(U) ** 2 * 4 * abs(exact)
            assert abs(lo[q, c]) <= 0.5 * np.spacing(abs(hi[q, c]))
    cell0 = atoms.cell.array.copy()
    strain = np.array([[-3e-11, 0.0], [2e-19, 5e-21]])     # far below eps: I + e would be I
    X.deform(atoms, strain)
    cell_lo = atoms.info["cell_lo"]
    assert cell_lo[2].sum() == 0.0 and cell_lo[:, 2].sum() == 0.0
    assert atoms.cell.array[2, 2] == cell0[2, 2]
    _assert_deformed_exactly([(hi, lo, atoms.positions, atoms.arrays["positions_lo"]),
                              (cell0[:2], np.zeros((2, 3)), atoms.cell.array[:2],
                               cell_lo[:2])], strain)
    assert atoms.cell.array[1, 0] != cell0[1, 0] or cell_lo[1, 0] != 0.0
    assert cell_lo[1, 1] != 0.0                   # the 5e-21 strain, kept in the low part
    with pytest.raises(ValueError, match="2 x 2"):
        X.deform(atoms, np.eye(3))


@pytest.mark.parametrize("seed", [0, 3])
def test_low_parts_come_back_bit_for_bit_from_the_exact_extxyz(tmp_path, seed):
    """The package's exact extxyz (``io.write_packing``, every float by ``repr``) keeps both
    parts; through ASE's ``granular-extxyz`` format name too."""
    import ase.io
    from ase_granular import random_packing
    from ase_granular.io import read_packing, write_packing
    atoms = _with_cell_lo(random_packing(24, 0.85, tilt=0.3, seed=seed), seed)
    rng = np.random.default_rng(seed)
    lo = np.zeros((len(atoms), 3))
    lo[:, :2] = rng.uniform(-0.5, 0.5, (len(atoms), 2)) * np.spacing(atoms.positions[:, :2])
    atoms.arrays["positions_lo"] = lo
    for path, back in ((tmp_path / "a.extxyz", lambda p: read_packing(p)),
                       (tmp_path / "b.xyz", lambda p: ase.io.read(p, format="granular-extxyz"))):
        if path.suffix == ".extxyz":
            write_packing(path, atoms)
        else:
            ase.io.write(path, atoms, format="granular-extxyz")
        read = back(path)
        assert np.array_equal(read.positions, atoms.positions)
        assert np.array_equal(read.arrays["positions_lo"], lo)
        assert X.checked_lo(read.positions, read.arrays["positions_lo"])[1] > 0
        assert np.array_equal(read.cell.array, atoms.cell.array)
        assert np.array_equal(read.info["cell_lo"], atoms.info["cell_lo"])
        assert atoms.info["cell_lo"].any()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=-1e-6, max_value=1e-6), min_size=4, max_size=4),
       st.integers(min_value=0, max_value=2 ** 31))
def test_deform_is_exact_for_any_small_strain_and_restore_undoes_it(strain, seed):
    """deform(atoms, e) against exact rationals for random strains down to the subnormal
    (x + x e per coordinate, discs and cell), and a snapshot restores every part."""
    atoms = _with_cell_lo(_packing(4, 4, 1e-10, 18, 0.3), seed % 97)
    e = np.array(strain).reshape(2, 2)
    saved = X.snapshot(atoms)
    old = [(atoms.positions.copy(), atoms.arrays["positions_lo"].copy()),
           (atoms.cell.array.copy(), np.array(atoms.info["cell_lo"]))]
    X.deform(atoms, e)
    _assert_deformed_exactly([(old[0][0], old[0][1], atoms.positions,
                               atoms.arrays["positions_lo"]),
                              (old[1][0][:2], old[1][1][:2], atoms.cell.array[:2],
                               atoms.info["cell_lo"][:2])], e)
    X.restore(atoms, saved)
    assert np.array_equal(atoms.positions, old[0][0])
    assert np.array_equal(atoms.arrays["positions_lo"], old[0][1])
    assert np.array_equal(atoms.cell.array, old[1][0])
    assert np.array_equal(atoms.info["cell_lo"], old[1][1])

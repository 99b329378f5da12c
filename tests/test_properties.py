"""Property-based tests (hypothesis) of the calculator's public API against brute force.

Random systems (cells rotated so that a1 is not along x, tilted up to +-20,
rebased by random unimodular matrices, tiny (1e-12) to huge (1e12), aspect
ratios up to 10, Lz of either sign; bidisperse, polydisperse and giant discs
that overlap their own images; wrapped, unwrapped (up to 1e6 lattice vectors
away) and coincident discs; k in 1e-3..1e3, alpha 2, 2.5 or anything in
(1, 4)) are driven, on one cached ``GranularCalculator``, through random
sequences of what a user does to an ``Atoms`` (moves of every size, jumps,
image shifts, wraps, simple shears, box flips, affine strains, rebasings, a
radius changed in place, z and Lz changed, k/alpha/skin changed through
``calc.set``, discs added and deleted).  After every step a random subset of
the properties is asked in a random order (so that the calculator's
anticipation picks every kernel), the rest on a twin holding a deep copy of
the calculator, and all five (energy, energies, forces, stress, stresses) are
compared with ``tests/reference.py``.  Invariances (length scale with k fixed,
permutation, translation, lattice-equivalent cells) are checked on their own.

The precision floor, stated once and derived per case (:func:`floors`)
---------------------------------------------------------------------
Inputs are doubles: a coordinate of magnitude ``X`` is known to ``eps X``.
A pair vector ``D`` is formed from two such coordinates, a wrap and an image
vector, so each evaluation carries ``<= 4 eps X`` in ``D``, and a comparison
of two evaluations ``e = 8 eps X`` with::

    X = max|p_xy| + |b1| + |b2| + 2 r_max

(``b`` the reduced lattice basis: after the wrap a disc is within
``|b1| + |b2|`` of the origin, and image vectors reach ``2 r_max``; the
user's own basis vectors do not enter: a skewed basis of the same lattice
must cost no precision).  Per
contact (``delta = sigma - d``, ``f = k delta**(alpha-1)``) the force moves
by at most::

    radial      k (alpha-1) (delta+e)**(alpha-2) e            alpha >= 2
                k min(e**(alpha-1), (alpha-1)(delta-e)**(alpha-2) e)   alpha < 2
                (Lipschitz, or Hoelder where the slope diverges at contact)
    transverse  f min(e/d, 2)     (the direction; undefined for d <= e)

plus ``4 eps f`` of its own rounding: ``ferr``.  The tolerances are then,
per disc (elementwise; contacts summed, each disc half of each pair's
energy and virial, as the calculator and the reference split them)::

    forces_i    sum_c ferr_c
    energies_i  sum_c (f_hi e + 8 eps E_c) / 2 + 4 eps deg_i E_i
    stresses_i  sum_c (d ferr + f_hi e + 8 eps d f) / 2 / V
    energy, stress: the sums of those

with ``f_hi = k (delta+e)**(alpha-1)`` (a pair within ``e`` of contact may be
in one evaluation and not the other).  Near-threshold pairs
(``sigma <= d < sigma + e``) are included.  That is ``eps * X * stiffness``
made per contact.  The sums carry ``eps n_c E`` more for their order.

The reference is evaluated in the exactly reduced basis (Lagrange-Gauss in
rational arithmetic, each reduced vector rounded once; the same lattice, so
the same answer in exact arithmetic): its own rounding is then that of a
well-conditioned basis, whatever basis the user's cell has (in a raw basis
of condition 1e4 the brute force itself is off by hundreds of ulps).

Reproducibility: every test runs ``derandomize=True`` (examples fixed by the
test's name; no example database), ``deadline=None``.

Defects this layer reproduced at 48c5d68 are pinned as explicit
``@example`` s next to the tests that found them (fixed in c33081e and
88ffafb).  A test that fails because of a known, not yet fixed
defect gets ``@pytest.mark.xfail(strict=True, reason="issue N item M: ...")``,
so that the suite stays green and the mark must go when the fix lands.
"""
import copy
import math
import pickle
import subprocess
import sys
import textwrap
from fractions import Fraction

import numpy as np
import pytest
from ase import Atoms
from helpers import FUZZ_SCALE, PROPERTIES, all_properties
from hypothesis import HealthCheck, Phase, example, given, note, settings
from hypothesis import strategies as st
from reference import brute_force

from ase_granular import GranularCalculator

EPS = np.finfo(float).eps
GETTERS = {"energy": "get_potential_energy", "forces": "get_forces", "stress": "get_stress",
           "energies": "get_potential_energies", "stresses": "get_stresses"}

BASE = settings(derandomize=True, deadline=None, database=None, print_blob=False,
                phases=[Phase.explicit, Phase.generate, Phase.shrink],
                report_multiple_bugs=False,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])


# ================================================================== exact lattice
def exact_reduction(H):
    """Lagrange-Gauss reduction of the 2x2 basis ``H`` in rational arithmetic.

    Returns ``(M, Hr)``: ``M`` integer unimodular, ``Hr`` the exact ``M @ H``
    with each entry rounded once to double.
    """
    b = [[Fraction(float(H[r][c])) for c in range(2)] for r in range(2)]
    M = [[1, 0], [0, 1]]

    def dot(u, v):
        return u[0] * v[0] + u[1] * v[1]

    while True:
        if dot(b[1], b[1]) < dot(b[0], b[0]):
            b.reverse()
            M.reverse()
        m = round(dot(b[0], b[1]) / dot(b[0], b[0]))
        if m == 0:
            break
        b[1] = [b[1][c] - m * b[0][c] for c in range(2)]
        M[1] = [M[1][c] - m * M[0][c] for c in range(2)]
    return np.array(M), np.array([[float(x) for x in row] for row in b])


def reduced_cell(cell):
    """The 3x3 cell with its in-plane rows replaced by the exactly reduced basis."""
    out = np.array(cell, dtype=float)
    out[:2, :2] = exact_reduction(out[:2, :2])[1]
    return out


def unimodular_from(factors):
    """Integer 2x2 matrix of det +-1 from ``factors``: ints a (shear), 'swap', 'neg'."""
    U = np.eye(2, dtype=np.int64)
    for n, a in enumerate(factors):
        if a == "swap":
            E = np.array([[0, 1], [1, 0]])
        elif a == "neg":
            E = np.array([[1, 0], [0, -1]])
        elif n % 2:
            E = np.array([[1, a], [0, 1]])
        else:
            E = np.array([[1, 0], [a, 1]])
        U = E @ U
    assert abs(round(np.linalg.det(U))) == 1
    return U


# ================================================================== precision floor
def contacts(positions, Hr, radii, margin):
    """Ordered overlapping pairs (and images), with ``margin`` of slack, all images.

    Plain numpy in the reduced basis ``Hr``: every disc wrapped into the cell,
    every pair against every lattice vector that can reach ``2 r_max +
    margin``.  Returns ``(i, d, sigma)``, one row per ordered entry: each
    physical contact appears twice, once from each side (a self-image contact
    as ``+n`` and ``-n``).
    """
    p = np.asarray(positions, dtype=float)[:, :2]
    s = p @ np.linalg.inv(Hr)
    s -= np.floor(s)
    x = s @ Hr
    area = abs(np.linalg.det(Hr))
    reach = 2 * float(np.max(radii)) + margin
    # |coefficient of b_k| <= |D| / (distance between lattice lines along b_k) + 1
    heights = area / np.linalg.norm(Hr[::-1], axis=1)
    K = np.ceil(reach / heights).astype(int) + 1
    n1, n2 = np.meshgrid(np.arange(-K[0], K[0] + 1), np.arange(-K[1], K[1] + 1), indexing="ij")
    n = np.stack([n1.ravel(), n2.ravel()], axis=1)
    images = n @ Hr                                               # (M, 2)
    D = x[None, :, None, :] - x[:, None, None, :] + images[None, None]   # (N, N, M, 2)
    d = np.sqrt((D * D).sum(-1))
    sigma = (radii[:, None] + radii[None, :])[:, :, None] * np.ones(len(n))
    hit = d < sigma + margin
    zero = np.flatnonzero((n == 0).all(axis=1))[0]
    hit[np.arange(len(p)), np.arange(len(p)), zero] = False
    i = np.broadcast_to(np.arange(len(p))[:, None, None], hit.shape)
    return i[hit], d[hit], sigma[hit]


def floors(atoms, k, alpha, ulps=8.0):
    """The tolerance of every property for this configuration (module docstring)."""
    pos = atoms.positions
    radii = np.asarray(atoms.arrays["radius"], dtype=float)
    cell = atoms.cell.array
    Hr = exact_reduction(cell[:2, :2])[1]
    X = np.abs(pos[:, :2]).max() + np.linalg.norm(Hr, axis=1).sum() + 2 * radii.max()
    e = ulps * EPS * X
    i, d, sigma = contacts(pos, Hr, radii, e)
    delta = np.maximum(sigma - d, 0.0)
    f = k * delta ** (alpha - 1)
    f_hi = k * (delta + e) ** (alpha - 1)
    energy_c = k * delta ** alpha / alpha
    if alpha >= 2:
        radial = k * (alpha - 1) * (delta + e) ** (alpha - 2) * e
    else:
        lip = np.full_like(delta, np.inf)
        ok = delta > e
        lip[ok] = (alpha - 1) * (delta[ok] - e) ** (alpha - 2) * e
        radial = k * np.minimum(e ** (alpha - 1), lip)
    with np.errstate(divide="ignore"):
        transverse = f * np.minimum(e / d, 2.0)
    ferr = radial + transverse + 4 * EPS * f
    volume = abs(np.linalg.det(cell))
    n = len(atoms)

    def per_disc(values):
        return np.bincount(i, weights=values, minlength=n)

    deg = np.bincount(i, minlength=n)
    energies = 0.5 * per_disc(energy_c)
    tol_energies = 0.5 * per_disc(f_hi * e + 8 * EPS * energy_c) + 4 * EPS * deg * energies
    tol_forces = per_disc(ferr)
    tol_stresses = 0.5 * per_disc(d * ferr + f_hi * e + 8 * EPS * d * f) / volume
    return {"energy": tol_energies.sum() + EPS * len(i) * energies.sum(),
            "energies": tol_energies,
            "forces": tol_forces[:, None],
            "stress": tol_stresses.sum(),
            "stresses": tol_stresses[:, None],
            "X": X, "e": e, "contacts": len(i) // 2}


def reference(atoms, k, alpha):
    """Brute force in the exactly reduced basis (see the module docstring)."""
    return brute_force(atoms.positions, reduced_cell(atoms.cell.array),
                       atoms.arrays["radius"], k=k, alpha=alpha)


def assert_within(got, want, tol, names=PROPERTIES, what=""):
    """Elementwise ``|got - want| <= tol`` for each property, worst offender reported."""
    for name in names:
        a = np.asarray(got[name], dtype=float)
        b = np.asarray(want[name], dtype=float)
        assert a.shape == b.shape, f"{what}{name}: shape {a.shape} != {b.shape}"
        err = np.abs(a - b)
        bound = np.broadcast_to(tol[name], err.shape)
        bad = ~(err <= bound)
        if bad.any():
            w = tuple(int(q) for q in
                      np.unravel_index(np.argmax(np.where(bad, err - bound, -np.inf)), err.shape))
            raise AssertionError(
                f"{what}{name}{list(w)}: got {a[w]!r}, want {b[w]!r}, error {err[w]:.3e} > "
                f"floor {bound[w]:.3e} (e = {tol['e']:.3e}, X = {tol['X']:.3e}, "
                f"{tol['contacts']} contacts; {int(bad.sum())} entries off)")


def check(atoms, k, alpha, asked=PROPERTIES, what=""):
    """Every property against the reference: ``asked`` (in that order) through ASE
    on ``atoms``, the rest on a twin with a deep copy of its calculator.

    The twin holds the same cached list, snapshot and record of what was asked, so
    the rest comes from the same state; the original's record stays ``asked``, and
    the next configuration anticipates only those (so every kernel gets its turn).
    """
    got = {name: getattr(atoms, GETTERS[name])() for name in asked}
    rest = [name for name in PROPERTIES if name not in asked]
    if rest:
        twin = atoms.copy()
        twin.calc = copy.deepcopy(atoms.calc)
        got.update({name: getattr(twin, GETTERS[name])() for name in rest})
    assert_within(got, reference(atoms, k, alpha), floors(atoms, k, alpha), what=what)
    return got


# ================================================================== strategies
def unimodular(max_entry, max_factors=3):
    """Random integer matrices with det +-1 (products of elementary ones and swaps):
    with entries beyond 1 the basis gets skewed, both vectors long."""
    shear = st.integers(-max_entry, max_entry)
    return st.lists(st.one_of(shear, st.sampled_from(["swap", "neg"])),
                    max_size=max_factors).map(unimodular_from)


def row_tilts(max_m):
    """``[[1, 0], [m, +-1]]``: a2 -> +-a2 + m a1, a1 kept (the box flips' family)."""
    return st.tuples(st.integers(-max_m, max_m), st.sampled_from([1, -1])).map(
        lambda t: np.array([[1, 0], [t[0], t[1]]]))


def log_uniform(lo, hi):
    return st.floats(lo, hi).map(lambda u: 10.0 ** u)


@st.composite
def cells(draw, side=(-3.0, 3.0), max_tilt=20.0, rebase=row_tilts(3)):
    """3x3 cells ``R(theta) [[L, 0], [e L, A L]]`` rotated (a1 not along x), of side
    ``L = 10**side``, aspect ``A`` up to 10, tilt ``e`` up to ``max_tilt``, rebased
    by ``rebase`` (same lattice), ``Lz`` of either sign."""
    L = draw(log_uniform(*side))
    aspect = draw(st.floats(1.0, 10.0))
    tilt = draw(st.one_of(st.just(0.0), st.floats(-1.0, 1.0), st.floats(-max_tilt, max_tilt)))
    H = np.array([[L, 0.0], [tilt * L, aspect * L]])
    theta = draw(st.one_of(st.just(0.0), st.floats(0.0, 2 * math.pi)))
    c, s = math.cos(theta), math.sin(theta)
    H = draw(rebase) @ (H @ np.array([[c, s], [-s, c]]))
    cell = np.zeros((3, 3))
    cell[:2, :2] = H
    cell[2, 2] = draw(st.sampled_from([1.0, -1.0])) * L * draw(log_uniform(-1.0, 1.0))
    return cell


ALPHAS = st.one_of(st.sampled_from([2.0, 2.5]),
                   st.floats(1.0, 4.0, exclude_min=True, exclude_max=True))


@st.composite
def systems(draw, side=(-3.0, 3.0), max_tilt=20.0, rebase=row_tilts(3), max_n=40,
            image_exp=3, alphas=ALPHAS):
    """A dict describing one system; :func:`build` makes the Atoms and calculator."""
    cell = draw(cells(side=side, max_tilt=max_tilt, rebase=rebase))
    H = cell[:2, :2]
    area = abs(np.linalg.det(H))
    mode = draw(st.sampled_from(["bidisperse", "polydisperse", "giant"]))
    n = draw(st.integers(1, 8) if mode == "giant" or max_n <= 8 else
             st.one_of(st.integers(1, 8), st.integers(9, max_n)))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    ratio = draw(st.floats(1.0, 3.0))
    if mode == "polydisperse":
        shape = rng.uniform(1.0, ratio, n)
    else:
        shape = np.where(np.arange(n) < (n + 1) // 2, 1.0, ratio)
    phi = draw(st.floats(0.2, 1.5))
    radii = shape * math.sqrt(phi * area / (math.pi * np.sum(shape ** 2)))
    if mode == "giant":   # some discs reach past their own images
        shortest = np.linalg.norm(exact_reduction(H)[1], axis=1).min()
        big = rng.random(n) < 0.5
        big[0] = True
        radii[big] = draw(st.floats(0.3, 1.5)) * shortest * rng.uniform(1.0, 1.3, big.sum())
    positions = np.zeros((n, 3))
    positions[:, :2] = rng.random((n, 2)) @ H
    J = draw(st.sampled_from([0] + [10 ** q for q in range(image_exp + 1)]))
    if J:     # unwrapped: some discs many lattice vectors away
        picked = rng.random(n) < 0.5
        positions[picked, :2] += rng.integers(-J, J + 1, (int(picked.sum()), 2)) @ H
    for _ in range(draw(st.integers(0, n // 2))):   # coincident discs (maybe other images)
        a, b = rng.choice(n, 2, replace=False)
        positions[b, :2] = positions[a, :2]
        if rng.random() < 0.3:
            positions[b, :2] += rng.integers(-2, 3, 2) @ H
    positions[:, 2] = rng.normal(size=n) * abs(cell[2, 2])
    skin = draw(st.one_of(st.none(), st.floats(0.0, 1.0).map(lambda f: f * 2 * radii.mean())))
    # plain lists: a falsifying example prints every digit (numpy would round to 8)
    return {"cell": cell.tolist(), "positions": positions.tolist(), "radii": radii.tolist(),
            "k": draw(log_uniform(-3.0, 3.0)), "alpha": draw(alphas), "skin": skin}


def build(system):
    atoms = Atoms(numbers=np.zeros(len(system["radii"]), dtype=int),
                  positions=system["positions"], cell=system["cell"], pbc=(True, True, False))
    atoms.arrays["radius"] = np.array(system["radii"], dtype=float)
    atoms.calc = GranularCalculator(k=system["k"], alpha=system["alpha"], skin=system["skin"])
    return atoms


def scaled(system, s):
    """The same system in a unit of length ``1/s``: cell (Lz too), positions, radii, skin."""
    out = dict(system)
    for name in ("cell", "positions", "radii"):
        out[name] = (np.asarray(system[name]) * s).tolist()
    out["skin"] = None if system["skin"] is None else system["skin"] * s
    return out


# ------------------------------------------------------------------ operations
# what is asked after a step, in order: 1 to 5 properties (the rest: on a twin)
ASKS = st.tuples(st.permutations(PROPERTIES), st.integers(1, len(PROPERTIES))).map(
    lambda t: t[0][:t[1]])
SEED = st.integers(0, 2 ** 32 - 1)


COPY_ROUTES = ("pickle", "deepcopy", "calculator deepcopy", "calculator copy",
               "calculator pickle", "cloudpickle")


def operations(image_exp=3, rebase=row_tilts(3), max_shear=0.1, copies=False):
    """One thing a user does to an Atoms, as a tuple (printable, replayable), the
    properties then asked last; with ``copies``, also copying the Atoms or its
    calculator by one of :data:`COPY_ROUTES` and going on with the copy."""
    more = [st.tuples(st.just("copy"), st.sampled_from(COPY_ROUTES), ASKS)] if copies else []
    return st.one_of(
        *more,
        st.tuples(st.just("move"), st.floats(-12.0, 0.5), SEED, ASKS),
        st.tuples(st.just("jump"), SEED, ASKS),
        st.tuples(st.just("images"), st.integers(0, image_exp), SEED, ASKS),
        st.tuples(st.just("wrap"), ASKS),
        st.tuples(st.just("shear"), st.floats(-max_shear, max_shear), ASKS),
        st.tuples(st.just("flip"), st.sampled_from([-1, 1]), ASKS),
        st.tuples(st.just("strain"), st.lists(st.floats(-0.05, 0.05), min_size=4, max_size=4),
                  ASKS),
        st.tuples(st.just("rebase"), rebase, ASKS),
        st.tuples(st.just("radius"), SEED, st.floats(0.8, 1.25), ASKS),
        st.tuples(st.just("z"), st.floats(-3.0, 3.0), SEED, ASKS),
        st.tuples(st.just("lz"), st.floats(-1.0, 1.0), ASKS),
        st.tuples(st.just("model"), st.floats(-3.0, 3.0), ALPHAS, st.one_of(
            st.none(), st.floats(0.0, 1.0)), ASKS),
        st.tuples(st.just("add"), SEED, ASKS),
        st.tuples(st.just("delete"), SEED, ASKS),
        st.tuples(st.just("nothing"), ASKS),
    )


def copied(atoms, route):
    """A copy of ``atoms`` with its calculator (cached list and results) by ``route``."""
    if route == "pickle":
        return pickle.loads(pickle.dumps(atoms))
    if route == "deepcopy":
        return copy.deepcopy(atoms)
    if route == "cloudpickle":
        cloudpickle = pytest.importorskip("cloudpickle")
        return cloudpickle.loads(cloudpickle.dumps(atoms))
    out = atoms.copy()
    out.calc = {"calculator deepcopy": copy.deepcopy, "calculator copy": copy.copy,
                "calculator pickle": lambda c: pickle.loads(pickle.dumps(c))}[route](atoms.calc)
    return out


def apply(atoms, op):
    """Apply operation ``op`` to ``atoms`` (as a user would): in place, or for
    ``copy`` the copy to go on with.  Returns the Atoms to go on with."""
    name, *args, _asked = op
    if name == "copy":
        return copied(atoms, args[0])
    n = len(atoms)
    cell = atoms.cell.array.copy()
    H = cell[:2, :2]
    r = atoms.arrays["radius"]
    if name == "move":                       # every size, 1e-12 to 3 radii
        size, seed = args
        rng = np.random.default_rng(seed)
        atoms.positions[:, :2] += rng.normal(scale=10 ** size * r.mean(), size=(n, 2))
    elif name == "jump":                     # one disc anywhere in the cell
        rng = np.random.default_rng(args[0])
        atoms.positions[rng.integers(n), :2] = rng.random(2) @ H
    elif name == "images":                   # lattice-vector shifts of some discs
        q, seed = args
        rng = np.random.default_rng(seed)
        picked = rng.random(n) < 0.5
        m = rng.integers(-10 ** q, 10 ** q + 1, (int(picked.sum()), 2))
        if q == 0:   # to an image next to the cell: |p| stays within a few cells
            s = atoms.positions[picked, :2] @ np.linalg.inv(H)
            m -= np.floor(s).astype(np.int64)
        atoms.positions[picked, :2] += m @ H
    elif name == "wrap":
        atoms.wrap()
    elif name == "shear":                    # simple shear x += g y, discs carried along
        atoms.set_cell(cell @ np.array([[1, 0, 0], [args[0], 1, 0], [0, 0, 1]]),
                       scale_atoms=True)
    elif name == "flip":                     # tilt +-1: the same lattice
        cell[1] += args[0] * cell[0]
        atoms.set_cell(cell)
    elif name == "strain":                   # affine, discs carried along
        F = np.eye(3)
        F[:2, :2] += np.reshape(args[0], (2, 2))
        atoms.set_cell(cell @ F, scale_atoms=True)
    elif name == "rebase":                   # same lattice, positions untouched
        cell[:2, :2] = args[0] @ H
        atoms.set_cell(cell)
    elif name == "radius":                   # changed in place
        rng = np.random.default_rng(args[0])
        atoms.arrays["radius"][rng.integers(n)] *= args[1]
    elif name == "z":
        rng = np.random.default_rng(args[1])
        atoms.positions[:, 2] = rng.normal(size=n) * 10 ** args[0]
    elif name == "lz":                       # thickness: the volume of the stress only
        cell[2, 2] *= 10 ** args[0]
        atoms.set_cell(cell)
    elif name == "model":                    # k, alpha and skin through calc.set
        skin = None if args[2] is None else args[2] * 2 * r.mean()
        atoms.calc.set(k=10 ** args[0], alpha=args[1], skin=skin)
    elif name == "add":                      # a copy of a disc, anywhere
        rng = np.random.default_rng(args[0])
        extra = atoms[[int(rng.integers(n))]]
        extra.positions[0, :2] = rng.random(2) @ H
        atoms.extend(extra)
    elif name == "delete" and n > 1:
        del atoms[int(np.random.default_rng(args[0]).integers(n))]
    return atoms


def run_sequence(system, ops):
    atoms = build(system)
    check(atoms, system["k"], system["alpha"], what="initial: ")
    for step, op in enumerate(ops):
        note(f"step {step}: {op} ({atoms.calc.neighbour_list.builds} list builds so far)")
        atoms = apply(atoms, op)
        p = atoms.calc.parameters
        check(atoms, p["k"], p["alpha"], asked=op[-1], what=f"after step {step} {op[0]}: ")


def _two_discs(cell, positions, radii=(0.4, 0.4), k=1.0, alpha=2.0, skin=None):
    return {"cell": np.asarray(cell, dtype=float).tolist(),
            "positions": np.asarray(positions, dtype=float).tolist(),
            "radii": np.asarray(radii, dtype=float).tolist(), "k": k, "alpha": alpha,
            "skin": skin}


def _one_disc(side):
    """One disc of radius 0.6 side at (0.3, 0.4) side in a cube: it overlaps 4 images."""
    return scaled(_two_discs(np.eye(3), [[0.3, 0.4, 0.0]], radii=(0.6,)), side)


def _rotated_pair(theta=0.7, seed=0):
    """Two discs in a unit square cell rotated by theta (a1 not along x)."""
    c, s = math.cos(theta), math.sin(theta)
    cell = np.eye(3)
    cell[:2, :2] = [[c, s], [-s, c]]
    positions = np.zeros((2, 3))
    positions[:, :2] = np.random.default_rng(seed).random((2, 2)) @ cell[:2, :2]
    return _two_discs(cell, positions, radii=(0.45, 0.45))


ALL = list(PROPERTIES)
SKEWED = unimodular(3, 3)


# ================================================================== sequences
_ROTATED_TILTED = {
    "cell": [[0.5403023058681398, 0.8414709848078965, 0.0],
             [-2.5244129544236893, 1.6209069176044193, 0.0], [0.0, 0.0, 1.0]],
    "positions": [[-0.33690120674746726, 0.9732839289329044, -0.535669373161111],
                  [-0.019584487771942653, 0.06126779029747705, 0.36159505490948474]],
    "radii": [0.6909882989426709, 0.6909882989426709], "k": 1.0, "alpha": 2.0, "skin": None}


@settings(BASE, max_examples=50)
@example(system=_ROTATED_TILTED,                  # item 7 at 48c5d68: 1.2x the floor
         ops=[("images", 2, 2, ["energy"]), ("wrap", ["energy"])])
@given(system=systems(side=(-12.0, 12.0), image_exp=3, rebase=SKEWED),
       ops=st.lists(operations(image_exp=3, rebase=SKEWED, max_shear=5.0), min_size=5,
                    max_size=15))
def test_cached_calculator_through_random_operations(system, ops):
    """Everything at once: any side 1e-12 to 1e12, far images, skewed rebasings."""
    run_sequence(system, ops)


@settings(BASE, max_examples=FUZZ_SCALE * 60)
@given(system=systems(side=(-3.0, 3.0), image_exp=1, rebase=SKEWED),
       ops=st.lists(operations(image_exp=1, rebase=SKEWED, max_shear=1.0, copies=True),
                    min_size=4, max_size=12).filter(lambda ops: any(op[0] == "copy" for op in ops)))
def test_copies_through_random_operations(system, ops):
    """Copies of a cached calculator (every route: pickle, deep and shallow
    copies, cloudpickle) inside random operation sequences: the sequence goes
    on with the copy, whose list and results were cached, and every property
    after every later step is the reference's (a copy that kept a frozen view
    of its list's geometry would return its original's results after a move
    within the skin)."""
    run_sequence(system, ops)


@settings(BASE, max_examples=30)
@given(system=systems(image_exp=0),
       ops=st.lists(operations(image_exp=0), min_size=5, max_size=15))
def test_moderate_cells(system, ops):
    """Side 1e-3 to 1e3, discs within a few cells, bases within a tilt of reduced."""
    run_sequence(system, ops)


@settings(BASE, max_examples=20)
@example(system=_two_discs(np.eye(3), [[0.2 + 10 ** 6, 0.5, 0.0], [0.85, 0.5, 0.0]]),
         ops=[("wrap", ALL)])             # at 48c5d68: 65x the floor
@given(system=systems(image_exp=6),
       ops=st.lists(operations(image_exp=6), min_size=3, max_size=10))
def test_far_images_then_wraps(system, ops):
    """Discs up to 1e6 lattice vectors away, brought back by wraps and image shifts.

    The floor is that of the current input: after a wrap the positions are
    small again, and a fresh calculator is exact on them.
    """
    run_sequence(system, ops)


@settings(BASE, max_examples=30)
@example(system=_rotated_pair(), ops=[("shear", 20.0, ALL)] * 3)   # item 8 at 48c5d68: 26x
@example(system=_two_discs([[17.18380185, 2.0, 0.0], [25.27570278, 3.0, 0.0], [0, 0, 1.0]],
                           [[17.76447221, 2.08328352, 0.0], [1.12182852, 0.13152995, 0.0]],
                           radii=(0.39894228, 0.39894228)),
         ops=[])                           # item 8 at 48c5d68: 2.2x the floor, fresh
@given(system=systems(image_exp=0, rebase=SKEWED),
       ops=st.lists(operations(image_exp=0, rebase=SKEWED, max_shear=20.0), min_size=3,
                    max_size=10))
def test_skewed_bases(system, ops):
    """Cells rebased by unimodular matrices with entries up to 3, then rebased again
    and sheared by up to 20 per step (x += g y with a1 not along x), the skew
    accumulating: basis conditions up to ~1e4 and beyond."""
    run_sequence(system, ops)


@settings(BASE, max_examples=15)
@example(system=_one_disc(1e-7), ops=[])  # item 1 at 48c5d68: matscipy 'Zero cell volume'
@given(system=systems(side=(-12.0, -3.0), image_exp=0),
       ops=st.lists(operations(image_exp=0), min_size=2, max_size=8))
def test_tiny_cells(system, ops):
    """Cells of side 1e-12 to 1e-3 (discs, moves and skins scale with them)."""
    run_sequence(system, ops)


@settings(BASE, max_examples=15)
@example(system=_one_disc(1.5e9), ops=[])  # item 1 at 48c5d68: an empty list, E = 0
@given(system=systems(side=(3.0, 12.0), image_exp=0),
       ops=st.lists(operations(image_exp=0), min_size=2, max_size=8))
def test_huge_cells(system, ops):
    """Cells of side 1e3 to 1e12."""
    run_sequence(system, ops)


# ================================================================== invariances
def check_length_scale(system, s):
    """E(s) = s**alpha E(1) with k fixed; forces s**(alpha-1); stress s**(alpha-3)
    (energy per volume, V ~ s**3); per disc alike.  The floor is that of s = 1
    (with 12 ulps: two evaluations plus the rounding of the scaled inputs), scaled
    the same way (it is covariant), plus the rounding of the power of s."""
    k, alpha = system["k"], system["alpha"]
    atoms = build(system)
    base = all_properties(atoms)
    got = all_properties(build(scaled(system, s)))
    tol = floors(atoms, k, alpha, ulps=12)
    power = {"energy": alpha, "energies": alpha, "forces": alpha - 1,
             "stress": alpha - 3, "stresses": alpha - 3}
    want = {name: np.asarray(base[name]) * s ** power[name] for name in PROPERTIES}
    bound = dict(tol, **{name: tol[name] * s ** power[name] + 4 * EPS * np.abs(want[name])
                         for name in PROPERTIES})
    assert_within(got, want, bound, what=f"s = {s:.3e}: ")


@settings(BASE, max_examples=40)
@given(system=systems(side=(0.0, 0.0), image_exp=0), exponent=st.floats(-3.0, 3.0))
def test_length_scale(system, exponent):
    """Scales 1e-3 to 1e3."""
    check_length_scale(system, 10.0 ** exponent)


@settings(BASE, max_examples=40)
@example(system=_one_disc(1.0), exponent=math.log10(1.5e9))
@example(system=_one_disc(1.0), exponent=-7.0)
@given(system=systems(side=(0.0, 0.0), image_exp=0), exponent=st.floats(-12.0, 12.0))
def test_length_scale_full_range(system, exponent):
    """Scales 1e-12 to 1e12: the model has no unit of length."""
    check_length_scale(system, 10.0 ** exponent)


def fresh(atoms, system):
    atoms.calc = GranularCalculator(k=system["k"], alpha=system["alpha"], skin=system["skin"])
    return all_properties(atoms)


@settings(BASE, max_examples=30)
@given(system=systems(image_exp=0), seed=SEED)
def test_permutation(system, seed):
    """Relabelling the discs permutes the per-disc results and nothing else."""
    k, alpha = system["k"], system["alpha"]
    atoms = build(system)
    base = all_properties(atoms)
    order = np.random.default_rng(seed).permutation(len(atoms))
    got = fresh(atoms[order], system)
    tol = floors(atoms, k, alpha)
    want = dict(base, **{name: base[name][order] for name in ("energies", "forces", "stresses")})
    bound = dict(tol, **{name: tol[name][order] for name in ("energies", "forces", "stresses")})
    assert_within(got, want, bound)


def _worse(a, b):
    """Elementwise larger floor of two (the comparison is as loose as its worse side)."""
    return {name: np.maximum(a[name], b[name]) if name in PROPERTIES + ("X", "e") else a[name]
            for name in a}


@settings(BASE, max_examples=30)
@given(system=systems(image_exp=0), direction=st.floats(0.0, 2 * math.pi),
       exponent=st.floats(-12.0, 3.0))
def test_translation(system, direction, exponent):
    """A rigid translation by 1e-12 to 1e3 cell sizes changes nothing but the floor
    (through X; 12 ulps: two evaluations and the rounding of the shifted inputs)."""
    k, alpha = system["k"], system["alpha"]
    atoms = build(system)
    base = all_properties(atoms)
    moved = atoms.copy()
    size = 10.0 ** exponent * math.sqrt(abs(np.linalg.det(atoms.cell.array[:2, :2])))
    moved.positions[:, :2] += size * np.array([math.cos(direction), math.sin(direction)])
    got = fresh(moved, system)
    tol = _worse(floors(atoms, k, alpha, ulps=12), floors(moved, k, alpha, ulps=12))
    assert_within(got, base, tol)


def equivalent_bases(max_m):
    """Same-lattice bases a fresh calculator reduces without cancellation: a tilt of
    a2 by ``m a1`` (any m up to ``max_m``), a sign, a swap of the two vectors."""
    return st.tuples(row_tilts(max_m), st.booleans()).map(
        lambda t: t[0][::-1] if t[1] else t[0])


def check_lattice_equivalent(system, U, image_exp, seed, wrap=False):
    k, alpha = system["k"], system["alpha"]
    atoms = build(system)
    base = all_properties(atoms)
    other = atoms.copy()
    cell = other.cell.array.copy()
    cell[:2, :2] = U @ cell[:2, :2]
    other.set_cell(cell)                               # same lattice, discs untouched
    rng = np.random.default_rng(seed)
    picked = rng.random(len(other)) < 0.5              # and some discs at other images
    m = rng.integers(-10 ** image_exp, 10 ** image_exp + 1, (int(picked.sum()), 2))
    other.positions[picked, :2] += m @ cell[:2, :2]
    # the inputs now differ from the original ones by the rounding of the shifts:
    # ulps of the largest excursion, which a wrap does not undo
    tol = _worse(floors(atoms, k, alpha, ulps=12), floors(other, k, alpha, ulps=12))
    if wrap:                                           # all wrapped into the new cell
        other.wrap()
    got = fresh(other, system)
    assert_within(got, base, tol)


@settings(BASE, max_examples=30)
@given(system=systems(image_exp=0), U=equivalent_bases(50), image_exp=st.integers(0, 3),
       seed=SEED, wrap=st.booleans())
def test_lattice_equivalent_cells(system, U, image_exp, seed, wrap):
    """Rebasing (tilt by any m up to 50, sign, swap), image shifts of discs (up to
    1e3 lattice vectors) or a wrap: fresh calculators agree to the floor of each side."""
    check_lattice_equivalent(system, U, image_exp, seed, wrap)


@settings(BASE, max_examples=30)
@given(system=systems(image_exp=0), U=unimodular(3, 4), image_exp=st.integers(0, 3),
       seed=SEED, wrap=st.booleans())
def test_lattice_equivalent_skewed_cells(system, U, image_exp, seed, wrap):
    """Random unimodular rebasings with entries up to ~100 (both vectors long)."""
    check_lattice_equivalent(system, U, image_exp, seed, wrap)


# ================================================================== odd input
@settings(BASE, max_examples=20)
@example(system=_one_disc(1.0), dtype=np.float16)   # at 48c5d68: numba NotImplementedError
@given(system=systems(image_exp=0, max_n=12),       # at the second call (the change check)
       dtype=st.sampled_from([np.float32, np.float16, np.int64, np.int32, np.uint16]))
def test_real_radius_dtypes_are_read_as_their_values(system, dtype):
    """Radii of any real dtype: the results are those of their float64 values
    (integer radii: the system is scaled so that they round to 3 or more)."""
    if np.issubdtype(dtype, np.integer):
        system = scaled(system, 3.0 / min(system["radii"]))
        system["radii"] = np.round(system["radii"]).tolist()
    atoms = build(system)
    atoms.arrays["radius"] = np.asarray(system["radii"]).astype(dtype)
    k, alpha = system["k"], system["alpha"]
    got = all_properties(atoms)
    as_float = atoms.copy()
    as_float.arrays["radius"] = atoms.arrays["radius"].astype(float)
    assert_within(got, reference(as_float, k, alpha), floors(as_float, k, alpha))


NOT_REAL = {"bool": lambda r: r > 0, "complex": lambda r: r.astype(complex),
            "str": lambda r: r.astype(str), "bytes": lambda r: r.astype(bytes),
            "object str": lambda r: r.astype(str).astype(object)}


@settings(BASE, max_examples=10)
@example(system=_two_discs(np.eye(3), [[0.2, 0.3, 0.0], [0.75, 0.35, 0.0]]),
         kind="bool")                          # item 9 at 48c5d68: read as radius 1.0
@given(system=systems(image_exp=0, max_n=8), kind=st.sampled_from(sorted(NOT_REAL)))
def test_radii_that_are_not_real_numbers_are_refused(system, kind):
    atoms = build(system)
    atoms.arrays["radius"] = NOT_REAL[kind](np.asarray(system["radii"]))
    try:
        energy = atoms.get_potential_energy()
    except (TypeError, ValueError):
        return
    raise AssertionError(f"radii of dtype {atoms.arrays['radius'].dtype} accepted: E = {energy}")


_BAD_POSITIONS = textwrap.dedent("""
    import numpy as np
    from ase_granular import GranularCalculator, random_packing
    for columns in (2, 1):        # (N, 1) corrupted the heap at 48c5d68: last
        atoms = random_packing(6, 0.9, seed=1)
        atoms.calc = GranularCalculator()
        atoms.arrays["positions"] = np.ascontiguousarray(atoms.positions[:, :columns])
        try:
            print(columns, "accepted", atoms.get_potential_energy(), flush=True)
        except (TypeError, ValueError):
            print(columns, "refused", flush=True)
""")


def test_positions_of_the_wrong_shape_are_refused():
    """In a subprocess: an out-of-bounds read may abort the interpreter (item 9: at
    48c5d68 (N, 2) was accepted and (N, 1) aborted with 'free(): invalid next size')."""
    run = subprocess.run([sys.executable, "-c", _BAD_POSITIONS], capture_output=True,
                         text=True, timeout=300)
    lines = run.stdout.split("\n")
    assert run.returncode == 0 and lines[:2] == ["2 refused", "1 refused"], \
        (run.returncode, run.stdout, run.stderr[-300:])

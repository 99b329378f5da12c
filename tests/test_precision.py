"""Forces and stress to round-off, against an extended-precision evaluation.

The reference is independent of the package: every pair and every image
``n1 a1 + n2 a2`` (|n| <= 2) in numpy's long double (80-bit on x86).  A pair
vector in double precision cannot be better than about one ulp of the
coordinates, so a pair force is good to a few ulps of ``max |p|`` times
``1 + delta/d`` (k = 1, alpha = 2: along the pair the force is linear in the
pair vector; across it the direction carries ``ulp / d``, which matters only
for discs that nearly coincide).  The stress is a sum of terms ``D f``: with
overlaps of order 1 its round-off is a few eps times ``sum |D| |f|`` (measured
about 3; 7 to 9 before the positions stopped going through fractional
coordinates and the virial through every pair); near jamming each term
carries the overlap's rounding, and the bound is a few ``ulp k sum |D| / V``.
"""
import numpy as np
import pytest

from ase_granular import GranularCalculator, random_packing
from ase_granular.analysis import contact_network

from reference import LD, long_double_forces_virial

@pytest.mark.skipif(np.finfo(LD).eps >= np.finfo(float).eps, reason="no extended precision")
def test_forces_and_stress_to_round_off(rng):
    atoms = random_packing(120, 0.92, tilt=0.3, seed=8)
    cell = atoms.cell.array
    # unwrapped coordinates: some discs several lattice vectors away
    jump = rng.integers(-3, 4, size=(len(atoms), 2)).astype(float)
    atoms.positions[:, :2] += jump @ cell[:2, :2]
    atoms.calc = GranularCalculator(skin=0.3)
    ulp = np.spacing(np.abs(atoms.positions[:, :2]).max())
    for step in range(4):
        got = atoms.get_forces()[:, :2]
        want, W, scale = long_double_forces_virial(atoms.positions, cell, atoms.arrays["radius"])
        assert abs(want).max() > 1e-2      # discs in contact
        err = float(abs(got - want).max())
        assert err <= 8 * ulp, (step, err / ulp)
        # stress: round-off of a sum of terms |D| |f| (about 1 each), relative to that sum
        volume = abs(np.linalg.det(cell))
        stress = atoms.get_stress()[[0, 1, 5]]
        err = float(abs(stress + np.asarray(W / volume, dtype=float)).max())
        assert err <= 16 * np.finfo(float).eps * float(scale / volume)
        atoms.positions[:, :2] += rng.normal(scale=1e-3, size=(len(atoms), 2))
    assert atoms.calc.neighbour_list.builds == 1   # the moves reused the list


def _pair_geometry(positions, cell, radii):
    """Every overlapping (i, j, image) with |n| <= 2, in double: (i, j, D, d, delta)."""
    x = positions[:, :2]
    H = cell[:2, :2]
    sigma = radii[:, None] + radii[None, :]
    out = []
    for n1 in range(-2, 3):
        for n2 in range(-2, 3):
            D = x[None, :, :] - x[:, None, :] + n1 * H[0] + n2 * H[1]
            d = np.sqrt((D ** 2).sum(-1))
            if n1 == 0 and n2 == 0:
                d[np.arange(len(x)), np.arange(len(x))] = np.inf
            i, j = np.nonzero(d < sigma)
            out.append((i, j, D[i, j], d[i, j], sigma[i, j] - d[i, j]))
    return [np.concatenate(parts) for parts in zip(*out)]


def _contact_set(atoms):
    """The contacts as a sorted list of (i, j, rounded branch vector): pair and image."""
    network = contact_network(atoms)
    return sorted(zip(network.i.tolist(), network.j.tolist(),
                      np.round(network.branch, 6).tolist()))


@pytest.mark.skipif(np.finfo(LD).eps >= np.finfo(float).eps, reason="no extended precision")
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forces_of_nearly_coincident_discs_within_the_floor(seed):
    """A pair force carries ``k eps |x| (1 + delta/d)``: for two discs at a
    distance ``d`` much below their overlap the direction between them is known
    only to ``eps |x| / d``.  Cached (moved within the skin, across the cell's
    edges) and fresh calculators both stay within that bound of a long-double
    evaluation, disc by disc, and find the same contacts."""
    rng = np.random.default_rng(seed)
    atoms = random_packing(100, 0.9, tilt=0.2, seed=seed)
    n = len(atoms)
    H = atoms.cell.array[:2, :2]
    for i, gap in zip(range(0, 8, 2), [1e-2, 1e-3, 1e-5, 1e-7]):
        # a close pair given one lattice vector apart: its pair vector is rounded
        angle = rng.uniform(0, 2 * np.pi)
        atoms.positions[i + 1, :2] = (atoms.positions[i, :2] + gap * np.array([np.cos(angle), np.sin(angle)])
                                      - H[rng.integers(2)])
    atoms.calc = GranularCalculator(skin=0.3)
    atoms.get_forces()
    for step in range(3):
        # common moves, so the close pairs stay close; some discs cross the cell's edges
        atoms.positions[:, :2] += rng.normal(scale=1e-9, size=(n, 2)) + rng.normal(scale=0.02, size=2)
        cached = atoms.get_forces()[:, :2]
        fresh_atoms = atoms.copy()
        fresh_atoms.calc = GranularCalculator(skin=0.3)
        fresh = fresh_atoms.get_forces()[:, :2]
        want = np.asarray(long_double_forces_virial(atoms.positions, atoms.cell.array,
                                                    atoms.arrays["radius"])[0], dtype=float)
        i, j, D, d, delta = _pair_geometry(atoms.positions, atoms.cell.array, atoms.arrays["radius"])
        bound = np.zeros(n)
        np.add.at(bound, i, 1 + delta / d)
        ulp = np.spacing(np.abs(atoms.positions[:, :2]).max())
        assert (delta / d).max() > 1e5                 # the near-coincident pairs are there
        assert abs(cached - want).max() > 1e3 * ulp     # the plain few-ulp bound fails here
        for got in (cached, fresh):
            err = abs(got - want).max(axis=1)
            assert (err <= 8 * ulp * np.maximum(bound, 1)).all(), (step, (err / (ulp * np.maximum(bound, 1))).max())
        assert atoms.calc.neighbour_list.builds == 1
        assert _contact_set(atoms) == _contact_set(fresh_atoms)


@pytest.mark.skipif(np.finfo(LD).eps >= np.finfo(float).eps, reason="no extended precision")
@pytest.mark.parametrize("pressure", [1e-3, 1e-5, 1e-7])
def test_stress_near_jamming_within_the_overlap_floor(pressure):
    """Each term ``D f`` carries ``|D| k eps |x|`` (the overlap's rounding times
    the stiffness), so the stress is good to a few ``eps |x| k sum |D| / V``
    over the contacts, whatever the pressure; relative to the stress that is
    ``eps |x| / delta``, far above a few eps near jamming."""
    from ase_granular import jam
    atoms = random_packing(64, 0.86, seed=3)
    atoms.calc = GranularCalculator()
    jam(atoms, pressure)
    cell = atoms.cell.array
    _, W, _ = long_double_forces_virial(atoms.positions, cell, atoms.arrays["radius"])
    volume = abs(np.linalg.det(cell))
    err = float(abs(atoms.get_stress()[[0, 1, 5]] + np.asarray(W / volume, dtype=float)).max())
    i, j, D, d, delta = _pair_geometry(atoms.positions, cell, atoms.arrays["radius"])
    floor = np.finfo(float).eps * np.abs(atoms.positions[:, :2]).max() * 0.5 * d.sum() / volume
    assert err <= 16 * floor, err / floor

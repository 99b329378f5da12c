"""Forces to the precision of the coordinates, against an extended-precision evaluation.

The reference is independent of the package: every pair and every image
``n1 a1 + n2 a2`` (|n| <= 2) in numpy's long double (80-bit on x86).  A pair
vector in double precision cannot be better than about one ulp of the
coordinates, so the force error is bounded by a few ulps of ``max |p|`` (k = 1,
alpha = 2: the force is linear in the pair vector).
"""
import numpy as np
import pytest

from ase_granular import GranularCalculator, random_packing

LD = np.longdouble


def long_double_forces(positions, cell, radii):
    a1, a2 = np.asarray(cell[0, :2], dtype=LD), np.asarray(cell[1, :2], dtype=LD)
    p = np.asarray(positions[:, :2], dtype=LD)
    H = np.array([a1, a2])
    p -= np.floor(p @ np.linalg.inv(H.astype(float)).astype(LD)) @ H   # wrap, in long double
    r = np.asarray(radii, dtype=LD)
    n = len(p)
    F = np.zeros((n, 2), dtype=LD)
    sigma = r[:, None] + r[None, :]
    for n1 in range(-2, 3):
        for n2 in range(-2, 3):
            D = p[None, :, :] - p[:, None, :] + n1 * a1 + n2 * a2   # from i to image of j
            d = np.sqrt((D ** 2).sum(-1))
            if n1 == 0 and n2 == 0:
                d[np.arange(n), np.arange(n)] = np.inf
            delta = np.maximum(sigma - d, 0)
            F -= ((delta / d)[:, :, None] * D).sum(1)   # force on i
    return F


@pytest.mark.skipif(np.finfo(LD).eps >= np.finfo(float).eps, reason="no extended precision")
def test_forces_to_a_few_ulps_of_the_coordinates(rng):
    atoms = random_packing(120, 0.92, tilt=0.3, seed=8)
    cell = atoms.cell.array
    # unwrapped coordinates: some discs several lattice vectors away
    jump = rng.integers(-3, 4, size=(len(atoms), 2)).astype(float)
    atoms.positions[:, :2] += jump @ cell[:2, :2]
    atoms.calc = GranularCalculator(skin=0.3)
    ulp = np.spacing(np.abs(atoms.positions[:, :2]).max())
    for step in range(4):
        got = atoms.get_forces()[:, :2]
        want = long_double_forces(atoms.positions, cell, atoms.arrays["radius"])
        assert abs(want).max() > 1e-2      # discs in contact
        err = float(abs(got - want).max())
        assert err <= 8 * ulp, (step, err / ulp)
        atoms.positions[:, :2] += rng.normal(scale=1e-3, size=(len(atoms), 2))
    assert atoms.calc.neighbour_list.builds == 1   # the moves reused the list

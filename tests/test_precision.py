"""Forces and stress to round-off, against an extended-precision evaluation.

The reference is independent of the package: every pair and every image
``n1 a1 + n2 a2`` (|n| <= 2) in numpy's long double (80-bit on x86).  A pair
vector in double precision cannot be better than about one ulp of the
coordinates, so the force error is bounded by a few ulps of ``max |p|`` (k = 1,
alpha = 2: the force is linear in the pair vector).  The stress is a sum of
terms ``D f``: its round-off is a few eps times ``sum |D| |f|`` (measured
about 3; 7 to 9 before the positions stopped going through fractional
coordinates and the virial through every pair).
"""
import numpy as np
import pytest

from ase_granular import GranularCalculator, random_packing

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

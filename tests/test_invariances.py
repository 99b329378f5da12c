"""Results do not depend on labels, origin, lattice basis or which image holds a disc."""
import numpy as np
import pytest
from helpers import all_properties, assert_matches

from ase_granular import GranularCalculator, random_packing


def props(atoms, **kw):
    atoms.calc = GranularCalculator(**kw)
    return all_properties(atoms)


@pytest.fixture(params=[(128, 0.9, 0.1), (7, 1.5, 2.3)], ids=["n128", "tiny"])
def packing(request):
    n, phi, tilt = request.param
    return random_packing(n, phi, tilt=tilt, seed=1)


def test_permutation(packing, rng):
    base = props(packing.copy(), alpha=2.5)
    order = rng.permutation(len(packing))
    perm = packing[order]
    got = props(perm, alpha=2.5)
    assert got["energy"] == pytest.approx(base["energy"], rel=1e-13)
    for name in ("forces", "energies", "stresses"):
        np.testing.assert_allclose(got[name], base[name][order], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(got["stress"], base["stress"], rtol=1e-12, atol=1e-15)


def test_rigid_translation(packing, rng):
    base = props(packing.copy())
    moved = packing.copy()
    moved.positions[:, :2] += rng.normal(scale=50.0, size=2)
    assert_matches(props(moved), base, rtol=1e-11)


@pytest.mark.parametrize("m", [1, -1, 7, -40])
def test_equivalent_tilts(packing, m):
    base = props(packing.copy())
    other = packing.copy()
    cell = other.cell.array.copy()
    cell[1, 0] += m * cell[0, 0]
    other.set_cell(cell)                      # same lattice, discs untouched
    assert_matches(props(other), base, rtol=1e-12)


def test_image_shifts_of_single_discs(packing, rng):
    base = props(packing.copy())
    shifted = packing.copy()
    n = rng.integers(-3, 4, size=(len(packing), 2))
    shifted.positions[:, :2] += n @ packing.cell.array[:2, :2]
    assert_matches(props(shifted), base, rtol=1e-12)


def test_rotation_of_cell_and_discs(packing):
    """Any in-plane basis: rotate everything; energy is invariant, vectors rotate."""
    base = props(packing.copy())
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])   # row-vector rotation x -> x R
    rot = packing.copy()
    rot.set_cell(packing.cell.array @ R)
    rot.positions = packing.positions @ R
    got = props(rot)
    assert got["energy"] == pytest.approx(base["energy"], rel=1e-12)
    np.testing.assert_allclose(got["forces"], base["forces"] @ R, rtol=1e-11, atol=1e-13)
    s3 = np.array([[base["stress"][0], base["stress"][5]], [base["stress"][5], base["stress"][1]]])
    s3r = R[:2, :2].T @ s3 @ R[:2, :2]
    np.testing.assert_allclose(got["stress"][[0, 1, 5]], [s3r[0, 0], s3r[1, 1], s3r[0, 1]],
                               rtol=1e-11, atol=1e-15)


def test_the_users_atoms_are_not_modified():
    atoms = random_packing(64, 0.9, tilt=3.4, seed=2)
    atoms.positions[:, :2] += 100.0                      # unwrapped
    before = atoms.copy()
    atoms.calc = GranularCalculator()
    all_properties(atoms)
    assert np.array_equal(atoms.positions, before.positions)
    assert np.array_equal(atoms.cell.array, before.cell.array)
    assert np.array_equal(atoms.arrays["radius"], before.arrays["radius"])
    assert set(atoms.arrays) == set(before.arrays)
    assert np.array_equal(atoms.pbc, before.pbc)

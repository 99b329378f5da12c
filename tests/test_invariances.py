"""Results do not depend on labels, origin, lattice basis or which image holds a disc."""
from fractions import Fraction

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


def test_exact_rebasings_of_any_condition_give_the_same_answers(rng):
    """A cell on a binary grid, so that M @ H is exact in doubles (the very same lattice),
    rebased by unimodular M of condition 1e2 to past 1e11 (the singular limit,
    docs/theory.md): every property as in the unrebased cell, to round-off."""
    atoms = random_packing(64, 0.9, tilt=0.2, seed=5)
    cell = atoms.cell.array.copy()
    cell[:2, :2] = np.round(cell[:2, :2] * 2 ** 6) / 2 ** 6   # about 10 bits
    atoms.set_cell(cell, scale_atoms=True)
    base = props(atoms.copy())
    H = cell[:2, :2]
    conditions = []
    for size in (2, 3, 5, 8, 12, 20, 30, 50, 80):
        M = np.eye(2, dtype=np.int64)
        for _ in range(2):
            M = np.array([[1, 0], [rng.integers(size // 2, size), 1]]) @ M
            M = np.array([[1, rng.integers(size // 2, size)], [0, 1]]) @ M
        rebased = M @ H
        exact = [[sum(int(M[r, k]) * Fraction(H[k, c]) for k in range(2)) for c in range(2)]
                 for r in range(2)]
        assert all(Fraction(rebased[r, c]) == exact[r][c] for r in range(2) for c in range(2))
        other = atoms.copy()
        cell3 = cell.copy()
        cell3[:2, :2] = rebased
        other.set_cell(cell3)                # same lattice, discs untouched
        condition = np.linalg.cond(rebased)
        try:
            got = props(other)
        except ValueError as error:
            assert "cell is singular" in str(error) and condition > 1e11, condition
            continue
        conditions.append(condition)
        assert_matches(got, base, rtol=1e-12)
    assert min(conditions) < 1e3 and max(conditions) > 1e10

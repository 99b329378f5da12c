"""Energy, forces and stress against the brute-force reference (all pairs, all images)."""
import numpy as np
import pytest
from helpers import all_properties, assert_matches, reference_of

from ase_granular import GranularCalculator, random_packing


@pytest.mark.parametrize("alpha", [2.0, 2.5, 3.3])
@pytest.mark.parametrize("n,phi,tilt", [
    (16, 0.9, 0.0), (64, 0.5, 0.1), (64, 0.84, -0.37), (128, 0.9, 0.45),
    (100, 1.2, 3.7), (64, 1.0, -12.4), (50, 0.9, 50.0), (50, 0.9, -50.0),
])
def test_random_packings(n, phi, tilt, alpha):
    atoms = random_packing(n, phi, tilt=tilt, seed=n + int(10 * phi))
    atoms.calc = GranularCalculator(alpha=alpha)
    ref = reference_of(atoms, alpha=alpha)
    assert ref["contacts"] > 0
    assert_matches(all_properties(atoms), ref)


@pytest.mark.parametrize("n,phi,tilt", [(1, 0.9, 0.0), (1, 3.0, 0.3), (2, 2.0, 0.0),
                                        (3, 1.5, -0.8), (5, 4.0, 7.3), (4, 0.9, 0.5)])
@pytest.mark.parametrize("alpha", [2.0, 2.5])
def test_tiny_cells_with_self_images(n, phi, tilt, alpha):
    """Cells narrower than a contact diameter: several images of one pair overlap."""
    atoms = random_packing(n, phi, tilt=tilt, seed=7)
    side = atoms.cell[0, 0]
    assert side < 2 * 2 * atoms.arrays["radius"].max()  # a disc reaches past its own image
    atoms.calc = GranularCalculator(alpha=alpha)
    ref = reference_of(atoms, alpha=alpha)
    got = all_properties(atoms)
    assert_matches(got, ref)
    # self-image forces cancel exactly, so the total force is zero
    assert np.abs(got["forces"].sum(axis=0)).max() < 1e-12 * max(1.0, np.abs(got["forces"]).max())


def test_single_disc_overlapping_its_own_images_has_known_energy():
    """One disc of radius r in a square cell of side L < 2r: four nearest images overlap."""
    from ase import Atoms
    r, side = 0.6, 1.0
    atoms = Atoms("X", positions=[[0.3, 0.4, 0.5]], cell=[side, side, 1.0], pbc=(1, 1, 0))
    atoms.arrays["radius"] = np.array([r])
    atoms.calc = GranularCalculator(alpha=2.0)
    # images at distance 1 (4 of them: 2 pairs) overlap by 0.2; at sqrt(2) none
    assert atoms.get_potential_energy() == pytest.approx(2 * 0.2 ** 2 / 2, rel=1e-14)
    sxx, syy = atoms.get_stress()[:2]
    # each pair: D = (1, 0) or (0, 1), f = 0.2 along D, stress -D f / V
    assert sxx == pytest.approx(-0.2, rel=1e-14) and syy == pytest.approx(-0.2, rel=1e-14)
    assert np.abs(atoms.get_forces()).max() == 0.0


@pytest.mark.parametrize("tilt", [0.2, 23.6])
def test_unwrapped_positions_far_outside_the_cell(tilt, rng):
    atoms = random_packing(64, 0.9, tilt=tilt, seed=3)
    atoms.calc = GranularCalculator(alpha=2.5)
    wrapped = all_properties(atoms)
    far = atoms.copy()
    shifts = rng.integers(-1000, 1000, size=(64, 2))
    far.positions[:, :2] += shifts @ atoms.cell.array[:2, :2]
    far.calc = GranularCalculator(alpha=2.5)
    ref = reference_of(atoms, alpha=2.5)
    # positions of ~1e4 L carry eps * 1e4 L of absolute error; a 1e-9 relative match is that floor
    assert_matches(all_properties(far), ref, rtol=1e-9)
    assert_matches(wrapped, ref)


def test_lz_scales_the_stress_only():
    atoms = random_packing(64, 0.9, tilt=0.1, seed=1, lz=1.0)
    thick = random_packing(64, 0.9, tilt=0.1, seed=1, lz=3.5)
    atoms.calc = GranularCalculator()
    thick.calc = GranularCalculator()
    assert thick.get_potential_energy() == pytest.approx(atoms.get_potential_energy(), rel=1e-14)
    np.testing.assert_allclose(thick.get_stress() * 3.5, atoms.get_stress(), rtol=1e-13, atol=0)


def test_no_contacts_gives_exact_zeros():
    atoms = random_packing(4, 0.01, seed=2)
    atoms.calc = GranularCalculator()
    assert reference_of(atoms)["contacts"] == 0
    got = all_properties(atoms)
    for name, value in got.items():
        assert np.all(np.asarray(value) == 0.0), name


def test_coincident_discs_finite_energy_zero_force():
    """Documented convention: d = 0 keeps k sigma^alpha / alpha, exerts no force or stress."""
    from ase import Atoms
    atoms = Atoms("X2", positions=[[2.0, 2.0, 0.0], [2.0, 2.0, 0.0]], cell=[5, 5, 1], pbc=(1, 1, 0))
    atoms.arrays["radius"] = np.array([0.5, 0.7])
    atoms.calc = GranularCalculator(k=2.0, alpha=2.5)
    got = all_properties(atoms)
    assert got["energy"] == pytest.approx(2.0 * 1.2 ** 2.5 / 2.5, rel=1e-14)
    assert np.all(np.isfinite(got["forces"])) and np.abs(got["forces"]).max() == 0.0
    assert np.abs(got["stress"]).max() == 0.0
    np.testing.assert_allclose(got["energies"], [got["energy"] / 2] * 2, rtol=1e-15)


def test_nearly_coincident_and_nearly_touching_discs(rng):
    """Overlaps near zero and distances near zero stay finite and match the reference."""
    from ase import Atoms
    for gap in (1e-300, 1e-160, 1e-12, 1e-6):
        atoms = Atoms("X2", positions=[[0.0, 1.0, 0.0], [gap, 1.0, 0.0]], cell=[5, 5, 1],
                      pbc=(1, 1, 0))
        atoms.arrays["radius"] = np.array([0.5, 0.7])
        atoms.calc = GranularCalculator()
        got = all_properties(atoms)
        assert all(np.all(np.isfinite(v)) for v in got.values())
        # a real (if tiny) separation keeps the repulsion along +x on disc 1
        assert got["forces"][1, 0] == pytest.approx(1.2 - gap, rel=1e-14)
        assert got["forces"][0, 1] == 0.0 and got["forces"][1, 1] == 0.0
    for gap in (1e-300, 1e-160, 1e-100):   # diagonal: both components tiny (subnormal r^2)
        atoms = Atoms("X2", positions=[[0.0, 0.0, 0.0], [gap, gap, 0.0]], cell=[5, 5, 1],
                      pbc=(1, 1, 0))
        atoms.arrays["radius"] = np.array([0.5, 0.7])
        atoms.calc = GranularCalculator()
        f = atoms.get_forces()
        np.testing.assert_allclose(f[1, :2], [1.2 / np.sqrt(2)] * 2, rtol=1e-13)
    for overlap in (1e-15, 1e-10, 1e-5):
        atoms = Atoms("X2", positions=[[1.0, 1.0, 0.0], [2.2 - overlap, 1.0, 0.0]], cell=[5, 5, 1],
                      pbc=(1, 1, 0))
        atoms.arrays["radius"] = np.array([0.5, 0.7])
        atoms.calc = GranularCalculator()
        delta = 1.2 - (atoms.positions[1, 0] - atoms.positions[0, 0])  # the overlap as represented
        assert atoms.get_potential_energy() == pytest.approx(delta ** 2 / 2, rel=1e-12)

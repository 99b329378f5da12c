"""The ASE calculator protocol: what is computed, when, and what is cached."""
import numpy as np
import pytest
from helpers import assert_matches, all_properties, reference_of

from ase_granular import GranularCalculator, random_packing


@pytest.fixture
def atoms():
    a = random_packing(64, 0.9, tilt=0.1, seed=1)
    a.calc = GranularCalculator()
    return a


def nudge(atoms, i=0):
    atoms.positions[i, 0] += 1e-4


def test_energy_only_computes_no_forces_or_stress(atoms):
    atoms.get_potential_energy()
    assert set(atoms.calc.results) == {"energy", "free_energy"}
    nudge(atoms)
    atoms.get_potential_energy()
    assert set(atoms.calc.results) == {"energy", "free_energy"}


def test_forces_only_pattern_never_pays_for_stress(atoms):
    for _ in range(3):
        atoms.get_forces()
        assert "stress" not in atoms.calc.results
        nudge(atoms)


def test_forces_and_stress_pattern_shares_one_pass(atoms, monkeypatch):
    atoms.get_forces()
    atoms.get_stress()
    passes = []
    original = atoms.calc._evaluate
    monkeypatch.setattr(atoms.calc, "_evaluate", lambda *a: passes.append(1) or original(*a))
    for step in range(4):
        nudge(atoms)
        atoms.get_forces()
        # the previous configuration asked for stress too: computed in the same pass
        assert "stress" in atoms.calc.results
        atoms.get_stress()
    assert len(passes) == 4
    assert_matches({"stress": atoms.get_stress()}, reference_of(atoms), names=["stress"])


def test_calculate_many_properties_at_once(atoms):
    atoms.calc.calculate(atoms, ["energy", "forces", "stress"])
    assert {"energy", "forces", "stress"} <= set(atoms.calc.results)
    assert_matches(atoms.calc.results, reference_of(atoms), names=["energy", "forces", "stress"])


def test_no_recalculation_without_change(atoms, monkeypatch):
    atoms.get_forces()
    calls = []
    original = atoms.calc._evaluate
    monkeypatch.setattr(atoms.calc, "_evaluate", lambda *a: calls.append(1) or original(*a))
    atoms.get_forces()
    atoms.get_potential_energy()
    assert calls == []
    assert atoms.calc.get_property("stress", atoms, allow_calculation=False) is None


def test_returned_arrays_are_copies(atoms):
    f = atoms.get_forces()
    f[:] = 123.0
    assert not np.any(atoms.get_forces() == 123.0)


def test_calculator_atoms_is_a_snapshot(atoms):
    atoms.get_potential_energy()
    snap = atoms.calc.atoms
    assert np.array_equal(snap.positions, atoms.positions)
    assert np.array_equal(snap.cell.array, atoms.cell.array)
    assert np.array_equal(snap.arrays["radius"], atoms.arrays["radius"])
    assert atoms.calc.get_potential_energy() == atoms.get_potential_energy()
    assert not atoms.calc.calculation_required(atoms, ["energy"])
    nudge(atoms)
    assert atoms.calc.calculation_required(atoms, ["energy"])


def test_one_calculator_for_two_systems():
    a = random_packing(32, 0.9, seed=1)
    b = random_packing(48, 1.0, seed=2, tilt=0.3)
    calc = GranularCalculator(alpha=2.5)
    for atoms in (a, b, a, b):
        atoms.calc = calc
        assert_matches(all_properties(atoms), reference_of(atoms, alpha=2.5))


def test_todict_round_trip():
    calc = GranularCalculator(k=3.0, alpha=2.5, skin=0.1)
    again = GranularCalculator(**calc.todict())
    assert again.parameters == calc.parameters


def test_parameters_changed_in_place_are_seen(atoms):
    """calc.parameters is a plain dict: edits that bypass set() still count."""
    atoms.get_forces()
    atoms.calc.parameters["k"] = 3.0
    atoms.calc.parameters["alpha"] = 2.5
    assert_matches(all_properties(atoms), reference_of(atoms, k=3.0, alpha=2.5))
    atoms.calc.parameters["k"] = -1.0
    with pytest.raises(ValueError, match="k must be positive"):
        atoms.get_potential_energy()


def test_explicit_radii_changed_in_place_are_seen():
    a = random_packing(32, 0.9, seed=3)
    radii = a.arrays.pop("radius")
    a.calc = GranularCalculator(radii=radii)
    a.get_forces()
    a.calc.parameters["radii"][4] *= 1.2
    a.arrays["radius"] = a.calc.parameters["radii"].copy()
    assert_matches(all_properties(a), reference_of(a))


@pytest.mark.parametrize("n", [1, 85, 86, 171, 300])
def test_change_detection_sees_any_single_change(n):
    """The exact comparison reads in blocks: a change in any element is seen, NaN too."""
    from ase_granular.calculator import changes
    rng = np.random.default_rng(n)
    pos, cell, pbc, rad = rng.random((n, 3)), rng.random((3, 3)), np.array([1, 1, 0], bool), \
        rng.random(n)
    same = (pos.copy(), cell.copy(), pbc.copy(), rad.copy())
    assert changes(pos, same[0], cell, same[1], pbc, same[2], rad, same[3]) == 0
    for flat in sorted({0, 1, 255, 256, 3 * n - 2, 3 * n - 1} & set(range(3 * n))):
        for value in (1.0, np.nan):
            moved = pos.copy()
            moved.ravel()[flat] += value
            assert changes(moved, pos, cell, cell, pbc, pbc, rad, rad) == 1, (flat, value)
    for q in sorted({0, n // 2, n - 1}):
        other = rad.copy()
        other[q] = np.nan
        assert changes(pos, pos, cell, cell, pbc, pbc, other, rad) == 8
    other_cell = cell.copy()
    other_cell[2, 2] = np.nextafter(cell[2, 2], 2.0)   # the smallest change
    assert changes(pos, pos, other_cell, cell, pbc, pbc, rad, rad) == 2
    assert changes(pos, pos, cell, cell, ~pbc, pbc, rad, rad) == 4

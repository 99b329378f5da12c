"""A reused neighbour list must give exactly what a fresh one gives."""
import numpy as np
import pytest
from ase import Atoms
from helpers import all_properties, assert_matches, reference_of

from ase_granular import GranularCalculator, random_packing


def fresh(atoms, **kw):
    """Properties from a new calculator (a fresh list) on a copy."""
    other = atoms.copy()
    other.calc = GranularCalculator(**kw)
    return all_properties(other)


def test_long_random_walk_with_jumps_and_shears(rng):
    """Small moves, occasional large jumps, wraps, shears, flips: every step equals the reference."""
    atoms = random_packing(40, 0.95, tilt=0.2, seed=5)
    calc = atoms.calc = GranularCalculator(alpha=2.5, skin=0.3)
    n = len(atoms)
    for step in range(160):
        kind = rng.random()
        if kind < 0.6:
            atoms.positions[:, :2] += rng.normal(scale=0.01, size=(n, 2))
        elif kind < 0.7:
            i = rng.integers(n)
            atoms.positions[i, :2] += rng.normal(scale=2.0, size=2)
        elif kind < 0.8:
            cell = atoms.cell.array.copy()
            cell[1, 0] += rng.normal(scale=0.02) * cell[0, 0]
            atoms.set_cell(cell, scale_atoms=True)
        elif kind < 0.87:
            atoms.set_cell(atoms.cell.array * (1 + rng.normal(scale=0.003)), scale_atoms=True)
        elif kind < 0.94:
            cell = atoms.cell.array.copy()
            cell[1, 0] += rng.choice([-1, 1]) * cell[0, 0]  # the same lattice
            atoms.set_cell(cell)
        else:
            atoms.wrap()
        assert_matches(all_properties(atoms), reference_of(atoms, alpha=2.5))
    builds = calc.neighbour_list.builds
    assert 1 < builds < 100, builds  # both paths ran: reuse and rebuild


def test_reused_list_equals_fresh_list(rng):
    atoms = random_packing(256, 0.9, tilt=0.1, seed=11)
    calc = atoms.calc = GranularCalculator()
    all_properties(atoms)
    reused = 0
    for _ in range(60):
        atoms.positions[:, :2] += rng.normal(scale=2e-3, size=(len(atoms), 2))
        cell = atoms.cell.array.copy()
        cell[1, 0] += 1e-3 * cell[0, 0]
        atoms.set_cell(cell, scale_atoms=True)
        before = calc.neighbour_list.builds
        got = all_properties(atoms)
        reused += calc.neighbour_list.builds == before
        assert_matches(got, fresh(atoms), rtol=1e-13)
    assert reused > 30


def test_small_shear_steps_do_not_rebuild_each_step():
    atoms = random_packing(256, 0.9, seed=2)
    calc = atoms.calc = GranularCalculator(skin=0.2)
    atoms.get_stress()
    for step in range(1, 301):
        cell = atoms.cell.array.copy()
        cell[1, 0] = 1e-4 * step * cell[1, 1]
        atoms.set_cell(cell, scale_atoms=True)
        atoms.get_forces()
        atoms.get_stress()
    # |E| grows by 1e-4 per step; the bound allows 0.2 / (2 * 0.7 + 0.2) = 0.125 of strain
    assert calc.neighbour_list.builds <= 2
    assert_matches(all_properties(atoms), reference_of(atoms))


def _two_discs(gap_x, radius=0.5, side=10.0):
    atoms = Atoms("X2", positions=[[2.0, 5.0, 0.0], [2.0 + gap_x, 5.0, 0.0]],
                  cell=[side, side, 1.0], pbc=(1, 1, 0))
    atoms.arrays["radius"] = np.array([radius, radius])
    return atoms


def test_bound_motion_edge():
    """A pair just outside the list that closes by just more than the skin is caught."""
    skin, eps = 0.2, 1e-9
    atoms = _two_discs(1.0 + skin + eps)
    calc = atoms.calc = GranularCalculator(skin=skin)
    assert atoms.get_potential_energy() == 0.0 and calc.neighbour_list.n_pairs == 0
    u = 0.5 * (skin + 3 * eps)   # each disc moves towards the other: contact by eps
    atoms.positions[0, 0] += u
    atoms.positions[1, 0] -= u
    assert atoms.get_potential_energy() == pytest.approx(reference_of(atoms)["energy"], rel=1e-6)
    assert atoms.get_potential_energy() > 0
    assert calc.neighbour_list.builds == 2


def test_bound_strain_edge():
    """A pair just outside the list brought into contact by compressing the cell is caught."""
    skin, eps = 0.2, 1e-9
    atoms = _two_discs(1.0 + skin + eps)
    calc = atoms.calc = GranularCalculator(skin=skin)
    atoms.get_potential_energy()
    g = (skin + 2 * eps) / (1.0 + skin + eps)   # compression that just makes contact
    atoms.set_cell(atoms.cell.array * np.array([1 - g, 1, 1])[:, None], scale_atoms=True)
    assert atoms.get_potential_energy() > 0
    assert atoms.get_potential_energy() == pytest.approx(reference_of(atoms)["energy"], rel=1e-6)
    assert calc.neighbour_list.builds == 2


def test_motion_below_the_bound_reuses():
    skin = 0.2
    atoms = _two_discs(1.5)
    calc = atoms.calc = GranularCalculator(skin=skin)
    atoms.get_potential_energy()
    atoms.positions[0, 0] += 0.49 * skin
    atoms.get_potential_energy()
    assert calc.neighbour_list.builds == 1


def test_wrapping_and_box_flips_do_not_rebuild():
    atoms = random_packing(128, 0.9, tilt=0.45, seed=4)
    calc = atoms.calc = GranularCalculator()
    first = all_properties(atoms)
    flipped = atoms.copy()
    cell = flipped.cell.array.copy()
    cell[1, 0] -= cell[0, 0]          # tilt 0.45 -> -0.55: the same lattice
    flipped.set_cell(cell)
    flipped.wrap()
    flipped.calc = calc
    assert_matches(all_properties(flipped), first, rtol=1e-13)
    assert calc.neighbour_list.builds == 1


def test_in_place_changes_are_seen():
    atoms = random_packing(64, 0.9, seed=8)
    calc = atoms.calc = GranularCalculator()
    atoms.get_forces()
    atoms.positions[3, 0] += 0.05               # in place
    assert_matches(all_properties(atoms), reference_of(atoms))
    atoms.arrays["radius"][5] *= 1.1            # in place
    assert_matches(all_properties(atoms), reference_of(atoms))
    calc.set(k=2.5, alpha=3.0)
    assert_matches(all_properties(atoms), reference_of(atoms, k=2.5, alpha=3.0))
    atoms.cell[0, 0] *= 0.99                    # in place, without moving discs
    assert_matches(all_properties(atoms), reference_of(atoms, k=2.5, alpha=3.0))


def test_explicit_radii_parameter():
    atoms = random_packing(64, 0.9, seed=8)
    radii = atoms.arrays.pop("radius") * 1.05
    atoms.calc = GranularCalculator(radii=radii, alpha=2.5)
    got = all_properties(atoms)
    atoms.arrays["radius"] = radii
    assert_matches(got, reference_of(atoms, alpha=2.5))


@pytest.mark.parametrize("moves_before_jump", [0, 1, 2, 3])
def test_image_jumps_at_every_stage_after_a_cell_change(rng, moves_before_jump):
    """A disc moved by a lattice vector (the user wrapping it) is not motion, whether
    it happens at the first, second or a later update in a new cell."""
    atoms = random_packing(60, 0.9, tilt=0.2, seed=9)
    calc = atoms.calc = GranularCalculator(skin=0.3)
    n = len(atoms)
    atoms.get_forces()
    for _ in range(3):
        cell = atoms.cell.array.copy()
        cell[1, 0] += 2e-3 * cell[0, 0]
        atoms.set_cell(cell, scale_atoms=True)
        for _ in range(moves_before_jump):
            atoms.positions[:, :2] += rng.normal(scale=2e-4, size=(n, 2))
            assert_matches(all_properties(atoms), reference_of(atoms))
        jumped = rng.choice(n, size=10, replace=False)
        atoms.positions[jumped, :2] += rng.integers(-2, 3, size=(10, 2)) @ cell[:2, :2]
        assert_matches(all_properties(atoms), reference_of(atoms))
        atoms.positions[:, :2] += rng.normal(scale=2e-4, size=(n, 2))
        assert_matches(all_properties(atoms), reference_of(atoms))
    assert calc.neighbour_list.builds == 1


@pytest.mark.parametrize("n, phi", [(1, 0.9), (3, 0.95), (40, 0.9), (300, 0.85)])
def test_direct_pairs_come_first(n, phi):
    """The list's layout the kernels rely on: the zero shift is lattice_shifts[0] and
    its entries (no image vector) lead the list; the kernels count them exactly."""
    from ase_granular.kernels import inner_count
    atoms = random_packing(n, phi, tilt=0.3, seed=n)
    atoms.calc = GranularCalculator(skin=0.5)
    atoms.get_forces()
    nl = atoms.calc.neighbour_list
    assert np.array_equal(nl.lattice_shifts[0], [0.0, 0.0])
    assert len(np.unique(nl.lattice_shifts, axis=0)) == len(nl.lattice_shifts)
    pv = atoms.calc.pair_view(atoms)
    direct = pv.image_p == 0
    count = int(direct.sum())
    assert direct[:count].all() and not direct[count:].any()
    assert inner_count.py_func(pv.image_p, pv.offset_sc) == count
    assert (count == 0) == (n == 1)       # a single disc has only self-images


def test_is_complete_answers_what_the_next_update_does(rng):
    """The list's one validity question, asked without changing anything, agrees with
    whether the next update reuses the list, under moves, wraps, shears and flips."""
    atoms = random_packing(64, 0.9, tilt=0.3, seed=21)
    calc = atoms.calc = GranularCalculator(skin=0.2)
    atoms.get_forces()
    nl = calc.neighbour_list
    answers = set()
    for step in range(80):
        kind = rng.random()
        if kind < 0.5:
            atoms.positions[:, :2] += rng.normal(scale=0.02, size=(len(atoms), 2))
        elif kind < 0.7:
            cell = atoms.cell.array.copy()
            cell[1, 0] += rng.normal(scale=0.03) * cell[0, 0]
            atoms.set_cell(cell, scale_atoms=True)
        elif kind < 0.85:
            atoms.wrap()
        else:
            cell = atoms.cell.array.copy()
            cell[1, 0] += rng.choice([-1, 1]) * cell[0, 0]   # the same lattice
            atoms.set_cell(cell)
        expected = nl.is_complete(atoms.positions, atoms.cell.array[:2, :2])
        assert nl.is_complete(atoms.positions, atoms.cell.array[:2, :2]) == expected
        before = nl.builds
        got = all_properties(atoms)
        assert (nl.builds == before) == expected, step
        assert_matches(got, reference_of(atoms))
        answers.add(expected)
    assert answers == {True, False}      # both answers were exercised

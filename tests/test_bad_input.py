"""Bad input raises a clear error naming the problem, and nothing is cached from it."""
import numpy as np
import pytest
from helpers import all_properties, assert_matches, reference_of

from ase_granular import GranularCalculator, random_packing


@pytest.fixture
def atoms():
    a = random_packing(32, 0.9, tilt=0.1, seed=1)
    a.calc = GranularCalculator()
    return a


def expect_error_then_recover(atoms, spoil, restore, error, match):
    good = reference_of(atoms)
    atoms.get_forces()                   # something cached for the good state
    spoil(atoms)
    for getter in (atoms.get_potential_energy, atoms.get_forces, atoms.get_stress):
        with pytest.raises(error, match=match):
            getter()                     # raised again: no result was cached
    restore(atoms)
    assert_matches(all_properties(atoms), good)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_positions(atoms, bad):
    old = atoms.positions[4].copy()

    def spoil(a):
        a.positions[4, 1] = bad

    def restore(a):
        a.positions[4] = old

    expect_error_then_recover(atoms, spoil, restore, ValueError, "positions contain NaN or inf")


def test_non_finite_z_position(atoms):
    old = atoms.positions[0].copy()

    def spoil(a):
        a.positions[0, 2] = np.nan

    def restore(a):
        a.positions[0] = old

    expect_error_then_recover(atoms, spoil, restore, ValueError, "positions contain NaN or inf")


def test_positions_too_large_for_a_small_cell():
    """Finite positions whose fractional coordinates overflow are refused, not NaN."""
    a = random_packing(8, 0.9, seed=2)
    cell = a.cell.array.copy()
    cell[:2, :2] *= 1e-3
    a.positions = a.positions * 1e-3
    a.set_cell(cell)
    a.arrays["radius"] = a.arrays["radius"] * 1e-3
    a.calc = GranularCalculator()
    a.get_forces()
    a.positions[3, 0] = 1.7e308      # finite, but its fractional coordinate is not
    with pytest.raises(ValueError, match="too large for the cell"):
        a.get_forces()


@pytest.mark.parametrize("value,match", [(0.0, "radii must be positive"),
                                         (-1.0, "radii must be positive"),
                                         (np.nan, "radii contain NaN or inf"),
                                         (np.inf, "radii contain NaN or inf")])
def test_bad_radius_in_atoms(atoms, value, match):
    old = atoms.arrays["radius"].copy()

    def spoil(a):
        a.arrays["radius"][3] = value

    def restore(a):
        a.arrays["radius"][:] = old

    expect_error_then_recover(atoms, spoil, restore, ValueError, match)


def test_missing_radii(atoms):
    old = atoms.arrays["radius"].copy()

    def spoil(a):
        del a.arrays["radius"]

    def restore(a):
        a.arrays["radius"] = old

    expect_error_then_recover(atoms, spoil, restore, ValueError, r"no radii.*arrays\['radius'\]")


def test_radii_of_wrong_length():
    a = random_packing(8, 0.9, seed=1)
    a.calc = GranularCalculator(radii=np.ones(7))
    with pytest.raises(ValueError, match=r"one entry per disc: expected shape \(8,\), got \(7,\)"):
        a.get_potential_energy()
    del a.arrays["radius"]
    a.calc = GranularCalculator()
    a.arrays["radius"] = np.ones(8)[:, None]   # ASE accepts per-atom arrays of any width
    with pytest.raises(ValueError, match="one entry per disc"):
        a.get_potential_energy()


@pytest.mark.parametrize("kwargs,error,match", [
    ({"alpha": 1.0}, ValueError, "alpha must be > 1"),
    ({"alpha": 0.5}, ValueError, "alpha must be > 1"),
    ({"alpha": np.nan}, ValueError, "alpha must be finite"),
    ({"k": 0.0}, ValueError, "k must be positive"),
    ({"k": -2.0}, ValueError, "k must be positive"),
    ({"k": "1"}, TypeError, "k must be a real number"),
    ({"alpha": None}, TypeError, "alpha must be a real number"),
    ({"skin": -0.1}, ValueError, "skin must be >= 0"),
    ({"skin": np.inf}, ValueError, "skin must be finite"),
    ({"radii": [1.0, -1.0]}, ValueError, "radii must be positive"),
    ({"radii": [[1.0, 1.0]]}, ValueError, "radii must be one number or a 1D array"),
    ({"radii": 0.0}, ValueError, "radii must be positive"),
    ({"radii": np.nan}, ValueError, "radii contain NaN"),
    ({"radii": ["a", "b"]}, TypeError, "radii must be an array of numbers"),
])
def test_bad_parameters(kwargs, error, match):
    with pytest.raises(error, match=match):
        GranularCalculator(**kwargs)
    calc = GranularCalculator()
    with pytest.raises(error, match=match):
        calc.set(**kwargs)
    assert calc.parameters["k"] == 1.0 and calc.parameters["alpha"] == 2.0  # left unchanged


@pytest.mark.parametrize("radius", [0.5, 0.62, np.float32(0.7), 1])
def test_one_radius_is_every_discs_radius(radius):
    """``radii=r`` (a number, as ASE's calculators take scalar parameters) is
    ``atoms.arrays['radius'] = r`` for every disc, and follows discs added later."""
    from helpers import all_properties, assert_matches
    from ase_granular.analysis import disc_radii, packing_fraction
    atoms = random_packing(12, 0.9, seed=3)
    for _ in range(2):
        by_number, by_array = atoms.copy(), atoms.copy()
        by_number.calc = GranularCalculator(radii=radius)
        by_array.arrays["radius"] = np.full(len(atoms), float(radius))
        by_array.calc = GranularCalculator()
        assert_matches(all_properties(by_number), all_properties(by_array), rtol=1e-14)
        np.testing.assert_array_equal(disc_radii(by_number), by_array.arrays["radius"])
        assert packing_fraction(by_number) == packing_fraction(by_array)
        atoms = atoms + atoms[:3]                  # more discs: the number follows


# Out-of-plane parts (z components of a1, a2; a tilted a3) are accepted
# (the model reads the xy projection; tests/test_cell_filters.py);
# what stays refused is a cell the model cannot read: an xy projection with no
# area, or no volume.
@pytest.mark.parametrize("edit,match", [
    (lambda c: c.__setitem__((2, 2), 0.0), r"the cell has no volume: \|det\(cell\)\| = 0.*"
                                           r"mask=\[1, 1, 0, 0, 0, 1\]"),
    (lambda c: c.__setitem__(2, c[0] + c[1]), r"no volume.*third vector \[.*\] lies in the plane"),
    (lambda c: c.__setitem__((1, slice(0, 2)), c[0, :2] * 2.0), "cell is singular"),
    (lambda c: c.__setitem__(1, [2 * c[0, 0], 2 * c[0, 1], 0.5]),   # 3D fine, projection not
     r"cell is singular: the xy projections .* mask=\[1, 1, 0, 0, 0, 1\]"),
    (lambda c: c.__setitem__((1, 1), np.nan), "cell contains NaN or inf"),
])
def test_bad_cells(atoms, edit, match):
    old = atoms.cell.array.copy()

    def spoil(a):
        cell = old.copy()
        edit(cell)
        a.cell.array[:] = cell

    def restore(a):
        a.cell.array[:] = old

    expect_error_then_recover(atoms, spoil, restore, ValueError, match)


@pytest.mark.parametrize("pbc,match", [((True, True, True), "pbc in z is not supported"),
                                       ((True, False, False), "periodic in x and y"),
                                       ((False, False, False), "periodic in x and y")])
def test_bad_pbc(atoms, pbc, match):
    def spoil(a):
        a.pbc = pbc

    def restore(a):
        a.pbc = (True, True, False)

    expect_error_then_recover(atoms, spoil, restore, ValueError, match)


def test_unknown_property_is_not_implemented(atoms):
    from ase.calculators.calculator import PropertyNotImplementedError
    with pytest.raises(PropertyNotImplementedError):
        atoms.get_dipole_moment()

"""Hard cases, each as a general property: units of length, exact contact, constraints,
copies, far excursions, odd dtypes and shapes, workflow edges, image counts, skewed bases."""
import copy
import re

import numpy as np
import pytest
from ase import Atoms
from ase.constraints import FixAtoms, FixedLine
from helpers import all_properties, assert_matches, reference_of
from reference import LD, as_array, brute_force, exactly_reduced, long_double_forces_virial

from ase_granular import GranularCalculator, jam, quasistatic_shear, random_packing
from ase_granular.analysis import contact_network, rattlers
from ase_granular.modes import vibrational_modes
from ase_granular.optimize import FIRE, fire_parameters


def scaled(atoms, s):
    """The same packing in a unit of length ``1/s``: in-plane cell, positions, radii."""
    out = atoms.copy()
    cell = out.cell.array.copy()
    cell[:2] *= s
    out.set_cell(cell, scale_atoms=True)
    out.arrays["radius"] = atoms.arrays["radius"] * s
    return out


# ------------------------------------------------------------------ length scale
@pytest.mark.parametrize("alpha", [2.0, 2.5])
def test_answers_do_not_depend_on_the_unit_of_length(alpha):
    """E(s) = s^alpha E(1) at fixed k, F(s) = s^(alpha-1) F(1), from 1e-12 to 1e12, and
    the very same list (so the same work) at every scale."""
    base = random_packing(50, 0.9, tilt=0.3, seed=3)
    base.calc = GranularCalculator(alpha=alpha)
    e1, f1, s1 = base.get_potential_energy(), base.get_forces(), base.get_stress()
    pairs1 = sorted(zip(*base.calc.neighbour_list.user_pairs()[:2]))
    assert e1 > 0
    for exponent in range(-12, 13, 2):
        s = 10.0 ** exponent
        atoms = scaled(base, s)
        atoms.calc = GranularCalculator(alpha=alpha)
        e = atoms.get_potential_energy()
        assert e == pytest.approx(s ** alpha * e1, rel=1e-12), s
        np.testing.assert_allclose(atoms.get_forces(), s ** (alpha - 1) * f1,
                                   rtol=0, atol=1e-11 * s ** (alpha - 1) * np.abs(f1).max())
        # the stress is energy per volume; Lz is not scaled: s^(alpha - 2)
        np.testing.assert_allclose(atoms.get_stress(), s ** (alpha - 2) * s1, rtol=0,
                                   atol=1e-11 * s ** (alpha - 2) * np.abs(s1).max())
        assert sorted(zip(*atoms.calc.neighbour_list.user_pairs()[:2])) == pairs1


def test_one_huge_disc_overlapping_another_has_its_energy():
    atoms = Atoms(numbers=[0, 0], positions=[[0, 0, 0], [1.5e9, 0, 0]],
                  cell=[[1e10, 0, 0], [0, 1e10, 0], [0, 0, 1]], pbc=(True, True, False))
    atoms.arrays["radius"] = np.array([1e9, 1e9])
    atoms.calc = GranularCalculator()
    assert atoms.get_potential_energy() == pytest.approx(0.5e9 ** 2 / 2, rel=1e-12)


# ------------------------------------------------------------------ exact contact
def lattice(kind, spacing, cols=6, rows=6, tilt=0.0):
    """Touching equal discs (diameter = spacing): triangular or square, optionally sheared."""
    h = spacing * np.sqrt(3) / 2 if kind == "triangular" else spacing
    shift = 0.5 if kind == "triangular" else 0.0
    pos = [((c + shift * (r % 2)) * spacing + tilt * r * h, r * h, 0.0)
           for r in range(rows) for c in range(cols)]
    cell = [[cols * spacing, 0, 0], [tilt * rows * h, rows * h, 0], [0, 0, 1.0]]
    atoms = Atoms(numbers=[0] * len(pos), positions=pos, cell=cell, pbc=(True, True, False))
    atoms.arrays["radius"] = np.full(len(pos), spacing / 2)
    return atoms


@pytest.mark.parametrize("kind", ["triangular", "square"])
@pytest.mark.parametrize("spacing", [1.4, 0.9, 1.0, 1 / 3, 7.3])
@pytest.mark.parametrize("alpha", [2.0, 2.5, 1.5])
def test_lattices_at_exact_contact(kind, spacing, alpha):
    """Pairs at contact within rounding: every consumer applies the energy's contact test,
    so nothing divides by a zero overlap and every count agrees."""
    atoms = lattice(kind, spacing)
    atoms.calc = GranularCalculator(alpha=alpha)
    energy = atoms.get_potential_energy()
    H = atoms.calc.get_hessian(atoms)
    assert np.all(np.isfinite(H.data))
    network = contact_network(atoms)
    assert np.all(network.overlap > 0) and np.all(np.isfinite(network.force))
    assert (energy > 0) == (len(network) > 0)
    # each contact of the network stores energy, and nothing else does
    e_contacts = np.sum(network.overlap ** alpha / alpha)
    assert energy == pytest.approx(e_contacts, rel=1e-9, abs=1e-300)
    modes = vibrational_modes(atoms)
    assert np.all(np.isfinite(modes.eigenvalues))
    assert len(modes.discs) == np.count_nonzero(~rattlers(network))


def test_random_pairs_within_ulps_of_contact(rng):
    for _ in range(300):
        sigma = rng.uniform(0.5, 2.0)
        angle = rng.uniform(0, 2 * np.pi)
        d = sigma * (1 + rng.integers(-3, 4) * np.finfo(float).eps)
        positions = [[5.0, 5.0, 0.0], [5.0 + d * np.cos(angle), 5.0 + d * np.sin(angle), 0.0]]
        atoms = Atoms(numbers=[0, 0], positions=positions, pbc=(True, True, False),
                      cell=[[10, 0, 0], [0, 10, 0], [0, 0, 1]])
        atoms.arrays["radius"] = np.array([0.5 * sigma, 0.5 * sigma])
        atoms.calc = GranularCalculator(alpha=rng.choice([1.5, 2.0, 2.5]))
        H = atoms.calc.get_hessian(atoms)
        assert np.all(np.isfinite(H.data))
        touching = len(contact_network(atoms)) > 0
        assert touching == (atoms.get_potential_energy() > 0)
        assert touching == (abs(H).sum() > 0)


# ------------------------------------------------------------------ constraints, fmax
@pytest.mark.parametrize("constraint", [FixAtoms([0]), FixedLine(1, [1, 0, 0])])
def test_fire_refuses_constraints_added_after_construction(constraint):
    atoms = random_packing(30, 0.9, seed=1)
    atoms.calc = GranularCalculator()
    opt = FIRE(atoms, logfile=None)
    atoms.set_constraint(constraint)
    before = atoms.positions.copy()
    with pytest.raises(ValueError, match="constraints"):
        opt.run(fmax=1e-6)
    with pytest.raises(ValueError, match="constraints"):
        opt.step()
    assert np.array_equal(atoms.positions, before)


def test_fire_converges_as_the_user_measures_it():
    """At the floor of the forces, the written-back state meets fmax by atoms.get_forces()."""
    for seed in range(4):
        atoms = random_packing(256, 0.88, seed=seed)
        atoms.calc = GranularCalculator()
        fmax = 1e-13
        assert FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=fmax, steps=100000)
        forces = atoms.get_forces()
        assert np.sqrt((forces ** 2).sum(axis=1)).max() < fmax


# ------------------------------------------------------------------ copies
def test_a_shallow_copy_of_the_calculator_is_independent():
    atoms = random_packing(40, 0.9, seed=2)
    atoms.calc = GranularCalculator()
    atoms.get_forces()
    other = atoms.copy()
    other.positions[:, :2] += np.random.default_rng(0).normal(scale=0.05, size=(40, 2))
    other.calc = copy.copy(atoms.calc)
    assert_matches(all_properties(other), reference_of(other))
    # the original, moved to where the copy went, must not take the copy's snapshot
    # for its own (with its old results)
    atoms.positions = other.positions
    assert_matches(all_properties(atoms), reference_of(atoms))


# ------------------------------------------------------------------ far excursions
@pytest.mark.parametrize("jump", [1e3, 1e6, 1e9, 1e12])
def test_far_excursions_leave_no_rounding_in_a_cached_list(jump):
    """A disc translated by many lattice vectors and back: the cached calculator gives
    the same bits as a fresh one on the same input."""
    atoms = random_packing(30, 0.9, tilt=0.2, seed=2)
    atoms.calc = GranularCalculator()
    atoms.get_forces()
    a1, a2 = atoms.cell.array[0], atoms.cell.array[1]
    for vector in (a1, a2, a1 - 3 * a2):
        positions = atoms.positions.copy()
        positions[3] += jump * vector
        atoms.positions = positions
        atoms.get_forces()
        positions = atoms.positions.copy()
        positions[3] -= jump * vector
        positions[:, :2] += 1e-3
        atoms.positions = positions
        cached = all_properties(atoms)
        fresh = atoms.copy()
        fresh.calc = GranularCalculator()
        for name, value in all_properties(fresh).items():
            assert np.array_equal(cached[name], value), name
    assert atoms.calc.neighbour_list.builds == 1


# ------------------------------------------------------------------ dtypes, shapes
@pytest.mark.parametrize("radius", [np.array(["0.5"] * 8), np.full(8, 0.5 + 0j),
                                    np.ones(8, dtype=bool), np.array([0.5] * 8, dtype=object)])
def test_radii_of_odd_dtype_are_refused(radius):
    atoms = random_packing(8, 0.9, seed=1)
    atoms.arrays["radius"] = radius
    atoms.calc = GranularCalculator()
    with pytest.raises(TypeError, match="radii must be an array of numbers"):
        atoms.get_potential_energy()
    with pytest.raises(TypeError, match="radii must be an array of numbers"):
        GranularCalculator(radii=radius)


@pytest.mark.parametrize("shape", [(8, 1), (8, 2), (8, 4)])
def test_positions_of_odd_shape_are_refused(shape):
    atoms = random_packing(8, 0.9, seed=1)
    atoms.calc = GranularCalculator()
    energy = atoms.get_potential_energy()
    good = atoms.arrays["positions"]
    atoms.arrays["positions"] = np.zeros(shape)
    with pytest.raises(ValueError, match="positions must have shape"):
        atoms.get_potential_energy()
    atoms.arrays["positions"] = good.astype(np.float32)
    with pytest.raises(TypeError, match="positions must be float64"):
        atoms.get_potential_energy()
    atoms.arrays["positions"] = good
    assert atoms.get_potential_energy() == energy


# ------------------------------------------------------------------ workflow edges
def test_jam_refuses_an_overlap_below_the_resolution():
    atoms = random_packing(16, 0.85, seed=1)
    atoms.calc = GranularCalculator(alpha=1.001)
    with pytest.raises(ValueError, match="below the double-precision resolution"):
        jam(atoms, 1e-3)


@pytest.mark.parametrize("n, alpha, ftol", [(16, 2.0, 1e-4), (64, 2.0, 1e-4), (64, 2.5, 1e-4),
                                            (64, 2.0, 1e-2), (256, 1.5, 1e-4)])
def test_jams_refusal_names_the_lowest_pressure_it_accepts(n, alpha, ftol):
    """Below the floor the error names the lowest target pressure ``jam`` accepts, what a
    sweep or an example can change (a sweep cannot set ftol): just below it jam refuses
    before any work, just above it the floors pass."""
    from ase_granular.jamming import _unresolvable, smallest_resolvable_pressure
    atoms = random_packing(n, 0.85, seed=1)
    atoms.calc = GranularCalculator(alpha=alpha)
    lowest = smallest_resolvable_pressure(atoms, ftol)
    assert 1e-300 < lowest < 1e-3
    assert _unresolvable(atoms, 1.02 * lowest, ftol) == ""
    before = atoms.positions.copy()
    with pytest.raises(ValueError, match=rf"raise the target pressure to at least "
                                         rf"{lowest:.2g}"):
        jam(atoms, 0.98 * lowest, ftol=ftol)
    np.testing.assert_array_equal(atoms.positions, before)      # refused before any work


@pytest.mark.parametrize("max_strain, step", [(np.inf, 0.01), (0.1, np.inf), (np.nan, 0.01),
                                              (0.1, 0.0), (-0.1, 0.01)])
def test_shear_refuses_non_finite_strains(max_strain, step):
    atoms = random_packing(16, 0.9, seed=1)
    atoms.calc = GranularCalculator()
    with pytest.raises(ValueError, match="strain"):
        quasistatic_shear(atoms, max_strain, step, fmax=1e-6, progress=False)


# ------------------------------------------------------------------ image counts
@pytest.mark.parametrize("skin, radius", [(1e6, None), (5000.0, None), (0.1, 2000.0)])
def test_absurd_image_counts_are_refused_at_once(skin, radius):
    atoms = random_packing(20, 0.9, seed=1)
    cell = np.diag([5.0, 5.0, 1.0])
    atoms.set_cell(cell, scale_atoms=True)
    if radius is not None:
        atoms.arrays["radius"][0] = radius
    atoms.calc = GranularCalculator(skin=skin)
    with pytest.raises(ValueError, match="entries per disc"):
        atoms.get_potential_energy()
    assert atoms.calc.neighbour_list.builds == 0     # refused before matscipy ran
    assert atoms.calc.results == {}


# ------------------------------------------------------------------ skewed bases
def _unimodular(rng, size, steps):
    M = np.eye(2, dtype=np.int64)
    for _ in range(steps):
        E = np.eye(2, dtype=np.int64)
        r = rng.integers(2)
        E[r, 1 - r] = rng.integers(-size, size + 1)
        M = E @ M
    return M


@pytest.mark.skipif(np.finfo(LD).eps >= np.finfo(float).eps, reason="no extended precision")
def test_skewed_cell_bases_keep_forces_to_round_off(rng):
    """Random unimodular rebasings (entries up to ~1e3, condition up to ~1e6) of a rotated
    cell: forces within a few ulps of max|p| of an extended-precision evaluation of the
    lattice the user gave (reduced exactly)."""
    base = random_packing(64, 0.9, seed=4)
    for trial in range(12):
        angle = rng.uniform(0, 2 * np.pi)
        R = np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
        H = base.cell.array[:2, :2] @ R
        user = _unimodular(rng, 6, 6) @ H           # a1 not along x, far from reduced
        atoms = base.copy()
        cell = np.eye(3)
        cell[:2, :2] = user
        atoms.set_cell(cell)
        atoms.positions[:, :2] = rng.random((64, 2)) @ H
        atoms.calc = GranularCalculator()
        reduced = np.eye(3, dtype=LD)
        reduced[:2, :2] = as_array(exactly_reduced(user), LD)
        want, _, _ = long_double_forces_virial(atoms.positions.astype(LD), reduced,
                                               atoms.arrays["radius"])
        ulp = np.spacing(np.abs(atoms.positions[:, :2]).max())
        assert abs(want).max() > 1e-2
        err = float(abs(atoms.get_forces()[:, :2] - want).max())
        assert err <= 8 * ulp, (trial, np.linalg.cond(user), err / ulp)


# ------------------------------------------------------------------ cells of extreme shape
# what the list refuses, by its messages: too many images, too long for doubles,
# a basis too skewed for doubles (docs/theory.md, "Cells the list accepts")
REFUSALS = "entries per disc|too long for its discs|too skewed to reduce"


def _two_discs(a1, a2):
    """Two overlapping discs near the origin of the cell with in-plane rows a1, a2."""
    atoms = Atoms(numbers=[0, 0], positions=[[1.0, 1.0, 0.5], [1.8, 1.3, 0.5]],
                  cell=[[a1[0], a1[1], 0], [a2[0], a2[1], 0], [0, 0, 1]],
                  pbc=(True, True, False))
    atoms.arrays["radius"] = np.array([0.5, 0.5])
    return atoms


def _answer_or_refusal(atoms):
    """All properties against the brute force on an exactly reduced basis of the same
    lattice, or a refusal that names its cause, caches nothing and leaves the Atoms alone.
    Returns whether there was an answer."""
    before = atoms.copy()
    atoms.calc = GranularCalculator()
    try:
        got = all_properties(atoms)
    except ValueError as error:
        assert re.search(REFUSALS, str(error)), error
        assert atoms.calc.results == {}
        assert atoms == before and np.array_equal(atoms.positions, before.positions)
        return False
    cell = atoms.cell.array.copy()
    cell[:2, :2] = as_array(exactly_reduced(cell))
    # the discs are near the origin: unwrapped, the reference rounds nothing
    want = brute_force(atoms.positions, cell, atoms.arrays["radius"], wrap=False)
    assert want["energy"] > 0
    assert_matches(got, want, rtol=1e-11)
    assert atoms == before and np.array_equal(atoms.positions, before.positions)
    return True


@pytest.mark.parametrize("exponent", [-200, -100, 100, -30, -5, -3, -2, -1, 0, 1, 2, 3, 5, 7,
                                      8, 9, 10, 15, 20, 21, 30, 50])
@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("along", [(1.0, 0.0), (0.0, 1.0)], ids=["x", "y"])
def test_cells_of_any_aspect_ratio_answer_or_refuse(exponent, which, along):
    """One lattice vector of any length from 1e-200 to 1e100 (either row, along x or
    along y, the other (0.06, 9.57)): the exact answer, or a refusal naming its cause,
    in well under a second; always an answer from 1e-1 to 1e7 (docs/theory.md)."""
    long = 10.0 ** exponent * np.asarray(along)
    rows = [(0.06, 9.57), (0.06, 9.57)]
    rows[which] = long
    answered = _answer_or_refusal(_two_discs(*rows))
    assert answered or not -1 <= exponent <= 7, "refused inside the accepted window"


@pytest.mark.parametrize("multiple", [1e10, 2.0 ** 52, 2.0 ** 53 + 2, 1e16, 1e19, 3e19])
@pytest.mark.parametrize("angle", [0.0, 0.7])
def test_bases_needing_huge_multipliers_answer_or_refuse(multiple, angle):
    """a2 = multiple * a1 + a perpendicular part (a lattice of spacing 1 and 1e8): up to
    2**53 the exact answer, beyond a refusal (the multiplier once overflowed int64 into
    a silent zero energy)."""
    c, s = np.cos(angle), np.sin(angle)
    a1 = np.array([c, s])
    a2 = multiple * a1 + 1e8 * np.array([-s, c])
    answered = _answer_or_refusal(_two_discs(a1, a2))
    assert answered == (multiple <= 2.0 ** 53)


@pytest.mark.skipif(np.finfo(LD).eps >= np.finfo(float).eps, reason="no extended precision")
def test_skewed_bases_up_to_the_singular_limit_keep_round_off(rng):
    """Rebasings M @ H of growing condition, M = [[2, 1], [1, 1]]**k and random unimodular
    ones, up to where the cell counts as singular (sin of the angle of a1, a2 below 1e-12,
    docs/theory.md): energy, forces and stress agree with an extended-precision evaluation
    of the lattice the doubles give, at every condition.  (Forming M @ H in doubles moves
    the lattice by about cond * eps: the reference is that of the rounded basis.)"""
    base = random_packing(64, 0.9, seed=4)
    H = base.cell.array[:2, :2]
    golden = np.array([[2, 1], [1, 1]], dtype=np.int64)
    bases = [np.linalg.matrix_power(golden, k) for k in range(2, 17)]
    bases += [_unimodular(rng, size, 8) for size in (10, 30, 100, 300)]
    conditions = []
    for M in bases:
        atoms = base.copy()
        cell = base.cell.array.copy()
        cell[:2, :2] = M @ H
        atoms.set_cell(cell)
        atoms.positions[:, :2] = rng.random((64, 2)) @ H
        atoms.calc = GranularCalculator()
        condition = np.linalg.cond(cell[:2, :2])
        try:
            forces, stress = atoms.get_forces()[:, :2], atoms.get_stress()[[0, 1, 5]]
        except ValueError as error:
            assert "cell is singular" in str(error) and condition > 1e11, condition
            continue
        conditions.append(condition)
        reduced = np.eye(3, dtype=LD)
        reduced[:2, :2] = as_array(exactly_reduced(cell), LD)
        want, W, scale = long_double_forces_virial(atoms.positions.astype(LD), reduced,
                                                   atoms.arrays["radius"])
        ulp = np.spacing(np.abs(atoms.positions[:, :2]).max())
        assert abs(want).max() > 1e-2
        err = float(abs(forces - want).max())
        assert err <= 8 * ulp, (condition, err / ulp)
        # the volume of the reduced basis: a skewed one's determinant loses digits
        volume = abs(reduced[0, 0] * reduced[1, 1] - reduced[0, 1] * reduced[1, 0])
        err = float(abs(stress + np.asarray(W / volume, dtype=float)).max())
        assert err <= 16 * np.finfo(float).eps * float(scale / volume), condition
        cell[:2, :2] = as_array(exactly_reduced(cell))
        want_energy = brute_force(atoms.positions, cell, atoms.arrays["radius"])["energy"]
        assert atoms.get_potential_energy() == pytest.approx(want_energy, rel=1e-12), condition
    assert max(conditions) > 1e10 and min(conditions) < 1e3

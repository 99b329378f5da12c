"""Contact analysis, rattlers, stresses, file I/O, progress bar and pictures."""
import io

import ase.io
import numpy as np
import pytest
from ase import Atoms
from matplotlib.image import imread

from ase_granular import GranularCalculator, random_packing
from ase_granular.backbone import find_rattlers
from ase_granular.analysis import (contact_network, contact_stress, coordination,
                                   isostatic_coordination, packing_fraction, packing_summary,
                                   power_law_fit, pressure, rattlers, shear_stress)
from ase_granular.io import RecordWriter, read_packing, read_records, write_packing
from ase_granular.progress import ProgressBar
from ase_granular.jamming import jam
from ase_granular.plotting import FORCE_COLOUR, plot_packing, plot_stress_strain


def discs(positions, radii, cell, k=1.0, alpha=2.0):
    xyz = np.zeros((len(positions), 3))
    xyz[:, :2] = positions
    atoms = Atoms(numbers=np.zeros(len(radii), dtype=int), positions=xyz, cell=cell,
                  pbc=(True, True, False))
    atoms.arrays["radius"] = np.array(radii, dtype=float)
    atoms.calc = GranularCalculator(k=k, alpha=alpha)
    return atoms


def triangular_lattice(cols=6, rows=6, spacing=1.0, radius=0.51):
    """Monodisperse triangular crystal in a rectangular periodic cell: 6 contacts each."""
    h = spacing * np.sqrt(3) / 2
    pos = [((c + 0.5 * (r % 2)) * spacing, r * h) for r in range(rows) for c in range(cols)]
    cell = [[cols * spacing, 0, 0], [0, rows * h, 0], [0, 0, 1.0]]
    return discs(pos, [radius] * len(pos), cell)


# ------------------------------------------------------------------ contacts
def test_contacts_across_the_boundaries_of_a_strongly_tilted_cell():
    L = 10.0
    cell = [[L, 0, 0], [3.3 * L, L, 0], [0, 0, 2.0]]
    # 0-1 touch through a1; 2-3 through a2 = (33, 10); nothing else touches
    pos = [(0.2, 5.0), (9.6, 5.3), (3.0, 9.8), (3.4 - 33.0, 0.4)]
    atoms = discs(pos, [0.5, 0.7, 0.5, 0.5], cell, k=2.0, alpha=2.5)
    net = contact_network(atoms)
    assert sorted(net.pairs()) == [(0, 1), (2, 3)]
    order = np.argsort(net.i)
    np.testing.assert_allclose(net.branch[order], [[-0.6, 0.3], [0.4, 0.6]], atol=1e-12)
    overlap = np.array([1.2 - np.hypot(0.6, 0.3), 1.0 - np.hypot(0.4, 0.6)])
    np.testing.assert_allclose(net.overlap[order], overlap, rtol=1e-12)
    np.testing.assert_allclose(net.force[order], 2.0 * overlap ** 1.5, rtol=1e-12)
    assert atoms.get_potential_energy() == pytest.approx(np.sum(2.0 * overlap ** 2.5 / 2.5),
                                                         rel=1e-12)


def test_contact_stress_equals_calculator_stress_at_any_tilt():
    atoms = random_packing(40, 0.95, tilt=2.7, lz=2.0, seed=3)
    atoms.calc = GranularCalculator(k=1.7, alpha=2.5)
    net = contact_network(atoms)
    sigma = contact_stress(net, atoms)
    s = atoms.get_stress()
    np.testing.assert_allclose(sigma, np.array([[s[0], s[5]], [s[5], s[1]]]) * 2.0,
                               rtol=1e-10, atol=1e-14)
    assert pressure(atoms) == pytest.approx(-0.5 * np.trace(sigma), rel=1e-10)
    assert shear_stress(atoms) == pytest.approx(sigma[0, 1], rel=1e-10)
    assert pressure(atoms) > 0  # overlapping discs push outwards


def test_triangular_crystal_with_a_small_disc_in_it():
    atoms = triangular_lattice()
    net = contact_network(atoms)
    assert len(net) == 108 and coordination(net) == 6.0
    assert not rattlers(net).any()
    phi_crystal = np.pi * 0.51 ** 2 / (np.sqrt(3) / 2)
    assert packing_fraction(atoms) == pytest.approx(phi_crystal, rel=1e-12)

    atoms.arrays["radius"][14] = 0.3  # sits in its cage without touching
    net = contact_network(atoms)
    assert len(net) == 102
    mask = rattlers(net)
    assert np.flatnonzero(mask).tolist() == [14]
    assert coordination(net) == pytest.approx(2 * 102 / 36)
    assert coordination(net, mask) == pytest.approx(2 * 102 / 35)


def test_rattler_removal_is_iterative():
    # a complete graph on 0-3 (3 contacts each) holds; 4-5-6 hang off it:
    # 6 has one contact, then 5 is left with two, then 4 with two
    core = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    tail = [(4, 0), (4, 1), (4, 5), (5, 2), (5, 6)]
    i, j = np.array(core + tail).T
    assert np.flatnonzero(find_rattlers(i, j, 8)).tolist() == [4, 5, 6, 7]
    # a triangle alone: two contacts each, all rattle
    assert find_rattlers([0, 1, 2], [1, 2, 0], 3).all()
    # a disc touching one other twice (two images) has two contacts
    assert find_rattlers([0, 0, 0, 1, 1, 2], [1, 1, 2, 2, 3, 3], 4).tolist() == [True] * 4


def test_isostatic_coordination():
    assert isostatic_coordination(100) == pytest.approx(2 * 199 / 100)
    assert isostatic_coordination(10 ** 9) == pytest.approx(4.0)


def test_power_law_fit_recovers_exponent():
    x = np.geomspace(1e-4, 1e-1, 7)
    assert power_law_fit(x, 3.0 * x ** 1.5) == pytest.approx((1.5, 3.0))


# ------------------------------------------------------------------ files
def test_extxyz_round_trip_is_exact(tmp_path):
    atoms = random_packing(20, 0.8, tilt=0.37, seed=5)
    atoms.positions += np.random.default_rng(0).normal(scale=1e-3, size=(20, 3)) * [1, 1, 0]
    atoms.arrays["radius"] *= 1.0 + 1e-9 * np.arange(20)
    atoms.info.update(target_pressure=1e-3 / 3, k=1.0)
    path = tmp_path / "packing.extxyz"
    write_packing(path, atoms)
    for back in (ase.io.read(path), read_packing(path)):
        assert np.array_equal(back.positions, atoms.positions)
        assert np.array_equal(back.arrays["radius"], atoms.arrays["radius"])
        assert np.array_equal(back.cell.array, atoms.cell.array)
        assert back.pbc.tolist() == [True, True, False]
        assert back.info["target_pressure"] == 1e-3 / 3
        back.calc = GranularCalculator()
        atoms.calc = GranularCalculator()
        assert back.get_potential_energy() == atoms.get_potential_energy()


@pytest.mark.parametrize("suffix", [".csv", ".jsonl"])
def test_records_are_written_line_by_line_and_read_back_exactly(tmp_path, suffix):
    path = tmp_path / f"records{suffix}"
    records = [{"step": n, "strain": n / 3, "shear_stress": -1e-5 / 7 * n} for n in range(3)]
    writer = RecordWriter(path)
    writer.write(records[0])
    assert read_records(path) == records[:1]  # on disk before the run ends
    for r in records[1:]:
        writer.write(r)
    writer.close()
    assert read_records(path) == records


def test_progress_bar_can_be_switched_off():
    shown, hidden = io.StringIO(), io.StringIO()
    for stream, enabled in ((shown, True), (hidden, False)):
        with ProgressBar(4, label="work", enabled=enabled, stream=stream) as bar:
            for _ in range(4):
                bar.update(1)
    assert "work" in shown.getvalue() and "4/4" in shown.getvalue()
    assert hidden.getvalue() == ""


# ------------------------------------------------------------------ pictures
@pytest.fixture(scope="module")
def jammed():
    atoms = random_packing(32, 0.86, seed=2)
    atoms.calc = GranularCalculator()
    jam(atoms, 1e-2)
    return atoms


def _has_colour(png, colour, tol=0.02):
    rgb = imread(png)[..., :3]
    target = np.array([int(colour[n:n + 2], 16) / 255 for n in (1, 3, 5)])
    return np.count_nonzero(np.abs(rgb - target).max(axis=-1) < tol)


def test_packing_picture_draws_discs_and_force_chains(tmp_path, jammed):
    jammed.set_cell(jammed.cell.array + [[0, 0, 0], [0.3 * jammed.cell[1, 1], 0, 0], [0, 0, 0]],
                    scale_atoms=True)
    with_forces, without = tmp_path / "forces.png", tmp_path / "discs.png"
    plot_packing(jammed, with_forces)
    plot_packing(jammed, without, forces=False)
    assert with_forces.stat().st_size > 10_000
    assert _has_colour(with_forces, FORCE_COLOUR) > 500
    assert _has_colour(without, FORCE_COLOUR) == 0
    assert len(np.unique(imread(without)[..., :3].reshape(-1, 3), axis=0)) > 10


def test_stress_strain_picture(tmp_path, jammed):
    records = [dict(packing_summary(jammed), strain=g) for g in (0.0, 0.1, 0.2)]
    path = tmp_path / "stress_strain.png"
    plot_stress_strain(records, path)
    assert path.stat().st_size > 10_000


@pytest.mark.parametrize("tilt, n, phi, seed", [(0.0, 64, 0.9, 1), (2.7, 40, 0.95, 3),
                                                (-0.4, 128, 0.86, 5), (0.3, 3, 1.2, 7)])
def test_contact_network_matches_an_independent_search(tilt, n, phi, seed):
    """The network read from the calculator's list against matscipy's own search, after
    moves that reuse the list, wrapped and unwrapped positions."""
    from reference import matscipy_contacts
    atoms = random_packing(n, phi, tilt=tilt, seed=seed)
    atoms.calc = GranularCalculator(k=1.3, alpha=2.5)
    rng = np.random.default_rng(seed)
    for step in range(4):
        net = contact_network(atoms)
        i, j, D = matscipy_contacts(atoms.positions, atoms.cell.array, atoms.arrays["radius"])
        assert len(net) == len(i) and net.pairs() == set(zip(i.tolist(), j.tolist()))
        # every contact of the oracle has its twin (same discs, same branch vector up
        # to rounding of positions ~10: 1e-12; a self-image contact as +D or -D)
        for a, b, v in zip(i.tolist(), j.tolist(), D):
            same = (net.i == a) & (net.j == b)
            gap = np.abs(net.branch[same] - v).max(axis=1)
            if a == b:
                gap = np.minimum(gap, np.abs(net.branch[same] + v).max(axis=1))
            assert gap.min() < 1e-12
        np.testing.assert_allclose(np.sort(net.distance), np.sort(np.linalg.norm(D, axis=1)),
                                   atol=1e-12)
        positions = atoms.positions.copy()
        positions[:, :2] += rng.normal(scale=0.01, size=(n, 2))
        positions[::3, :2] += 2 * atoms.cell.array[0, :2]       # unwrapped images
        atoms.positions = positions

"""A real jammed packing from an independent code (jamBashBulk, Van Hecke group).

16 bidisperse harmonic discs (radii 1.0 and 1.4, k = 1, alpha = 2) relaxed by
jamBashBulk at P = 1e-3 with the cell free; see shared/README.md.  The packing
is read through ASE, ``ase.io.read(path, format="jambashbulk")`` (the format
the package registers, :func:`ase_granular.io.read_jambashbulk`).  The file is
long-double text; Python's float keeps the nearest double, which is the
precision available here (the radius 1.3999999999999999112 printed by the file
is the double nearest 1.4 printed in long double: the code worked with double
inputs).

Measured with this package (double precision), against the log:
  energy           rel. error ~6e-14   (brute-force reference: ~7e-14)
  stress xx,yy,xy  abs. error <= 9e-17 (stress ~1e-3)
  max |force|      2.8e-15 (log: 1.3e-18 in long double)
  area vs L^2      2.2e-16 relative; phi 0 to 2.2e-16 relative.
Tolerances below follow from double precision, not from the measurements:
an overlap delta = sigma - d ~ 1e-3 is a difference of numbers ~2.4, so it
carries an absolute error ~eps * 2.4 ~ 5e-16, i.e. a relative error up to
~5e-13 (delta_min = 8e-5 here); the energy (sum of delta^2) is good to that
order, hence 1e-12 relative; a contact force k delta is good to ~5e-16 and a
disc has 3-5 contacts, hence |F| < 1e-14; a stress term D f / A is good to
~2.4 * 5e-16 / 91 ~ 1e-17 per contact, 33 contacts, hence 1e-15 absolute
(much tighter than the 1e-12 of the README, which it comfortably meets).
"""
from pathlib import Path

import ase.io
import numpy as np
import pytest

from ase_granular import GranularCalculator
from reference import brute_force

DATA = Path(__file__).resolve().parent / "data" / "jambashbulk"   # with its MIT licence
PACKING = DATA / "N16~P1e-3~0001.txt"
LOG = DATA / "logN16~P1e-3~0001.txt"

# columns of the log, as listed in shared/README.md
LOG_COLUMNS = ("packing", "N", "P0", "P", "alpha", "delta", "L", "phi", "Z", "rattlers",
               "sigma_xx", "sigma_yy", "sigma_xy", "U", "dU", "H", "dH", "time",
               "fire_iterations", "cg_iterations", "max_gradient")


def _parse_log(text):
    # README lists 22 tab-separated columns ending with the date.  The file
    # has one more value: after "max gradient component" comes a second
    # 8.6e+01 (equal to the "time" column), separated from the date by spaces
    # inside the last tab field.  Split on any whitespace and name the first
    # 21 values.
    tokens = text.split()
    assert len(tokens) == len(LOG_COLUMNS) + 2, tokens
    values = {name: float(tok) for name, tok in zip(LOG_COLUMNS, tokens)}
    values["date"] = tokens[-1]
    return values


@pytest.fixture(scope="module")
def jammed():
    # shipped in tests/data: a missing file is a broken checkout, not a reason to skip
    assert PACKING.is_file() and LOG.is_file(), f"jamBashBulk fixture missing from {DATA}"
    atoms = ase.io.read(PACKING, format="jambashbulk")
    log = _parse_log(LOG.read_text())
    n = len(atoms)
    assert n == 16 and int(log["N"]) == n
    atoms.calc = GranularCalculator(k=1.0, alpha=2.0)
    ref = brute_force(atoms.positions, atoms.cell.array, atoms.arrays["radius"],
                      k=1.0, alpha=2.0)
    return {"atoms": atoms, "log": log, "ref": ref}


def test_header_matches_log(jammed):
    """L1 = (L/(1+delta), 0), L2 = (L alpha, L (1+delta)); area = L^2."""
    atoms, log = jammed["atoms"], jammed["log"]
    L, a, d = log["L"], log["alpha"], log["delta"]
    cell = atoms.cell.array
    assert atoms.info["pressure"] == log["P"] == pytest.approx(1e-3, rel=1e-15)
    assert atoms.info["target_pressure"] == log["P0"] == pytest.approx(1e-3, rel=1e-15)
    np.testing.assert_allclose(cell[0], [L / (1 + d), 0.0, 0.0], rtol=1e-15, atol=0)
    np.testing.assert_allclose(cell[1], [L * a, L * (1 + d), 0.0], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(cell[2], [0.0, 0.0, 1.0])
    assert tuple(atoms.pbc) == (True, True, False)
    area = abs(np.linalg.det(cell[:2, :2]))
    assert area == pytest.approx(L * L, rel=1e-14)       # measured 2.2e-16
    assert atoms.get_volume() == pytest.approx(L * L, rel=1e-14)  # Lz = 1
    radii = atoms.arrays["radius"]
    np.testing.assert_array_equal(np.sort(radii), [1.0] * 8 + [1.4] * 8)
    # the first and last discs, as printed in the file (nearest doubles)
    np.testing.assert_array_equal(atoms.positions[0, :2],
                                  [float("8.8767069662298361795"), float("7.2547583839685033783")])
    np.testing.assert_array_equal(atoms.positions[-1, :2],
                                  [float("6.4855578360586323317"), float("7.4264381068616523774")])


def test_packing_fraction(jammed):
    atoms, log = jammed["atoms"], jammed["log"]
    area = abs(np.linalg.det(atoms.cell.array[:2, :2]))
    phi = np.pi * np.sum(atoms.arrays["radius"] ** 2) / area
    assert phi == pytest.approx(log["phi"], rel=1e-14)   # measured <= 2.2e-16


def test_energy(jammed):
    atoms, log, ref = jammed["atoms"], jammed["log"], jammed["ref"]
    e = atoms.get_potential_energy()
    assert e == pytest.approx(log["U"], rel=1e-12)       # measured -5.9e-14
    assert ref["energy"] == pytest.approx(log["U"], rel=1e-12)
    # per-disc energies (half of each pair) add up to the total
    energies = atoms.get_potential_energies()
    assert energies.shape == (16,) and np.all(energies > 0)  # no rattlers
    assert energies.sum() == pytest.approx(e, rel=1e-14)
    np.testing.assert_allclose(energies, ref["energies"], rtol=1e-11, atol=0)
    # the enthalpy jamBashBulk minimised: H = U + P A
    area = atoms.get_volume()
    assert e + log["P"] * area == pytest.approx(log["H"], rel=1e-14)


def test_stress(jammed):
    """jamBashBulk's sigma (energy / area, A = L^2) is ASE's stress times Lz = 1."""
    atoms, log, ref = jammed["atoms"], jammed["log"], jammed["ref"]
    s = atoms.get_stress() * atoms.cell.array[2, 2]
    expected = [log["sigma_xx"], log["sigma_yy"], log["sigma_xy"]]
    np.testing.assert_allclose(s[[0, 1, 5]], expected, rtol=0, atol=1e-15)  # measured 8.8e-17
    np.testing.assert_array_equal(s[2:5], 0.0)
    assert -(s[0] + s[1]) / 2 == pytest.approx(log["P"], rel=1e-12)
    np.testing.assert_allclose(s, ref["stress"], rtol=0, atol=1e-15)
    # per-disc stresses sum to the total
    stresses = atoms.calc.get_property("stresses", atoms)
    np.testing.assert_allclose(stresses.sum(axis=0), atoms.get_stress(), rtol=0, atol=1e-17)


def test_contacts(jammed):
    """33 contacts, Z = 2 * 33 / 16 = 4.125, no rattlers (as in the log)."""
    atoms, log, ref = jammed["atoms"], jammed["log"], jammed["ref"]
    assert ref["contacts"] == 33
    assert 2 * ref["contacts"] / len(atoms) == log["Z"] == 4.125

    # independently, from the calculator's own half list: every listed pair
    # (i, j, S) with |D| < r_i + r_j, D = (s_j - s_i + S) @ B, in the list's
    # internal disc order (radii too), mapped back with user_pairs()
    pv = atoms.calc.pair_view(atoms)
    s = pv.x_nc @ np.linalg.inv(pv.cell)
    D = (s[pv.j_p] - s[pv.i_p] + pv.shift_sc[pv.image_p]) @ pv.cell
    dist = np.linalg.norm(D, axis=1)
    sigma = pv.radius_n[pv.i_p] + pv.radius_n[pv.j_p]
    touching = dist < sigma
    assert touching.sum() == 33
    # not a borderline count: smallest overlap 8.3e-5, smallest gap 2.7e-3
    assert (sigma - dist)[touching].min() > 1e-5
    assert (dist - sigma)[~touching].min() > 1e-3
    # per disc (user numbering): every disc has >= 3 contacts (d + 1 in 2D),
    # so there are no rattlers, as the log says
    ui, uj = pv.user_pairs()
    per_disc = (np.bincount(ui[touching], minlength=16)
                + np.bincount(uj[touching], minlength=16))
    assert per_disc.sum() == 66 and per_disc.min() >= 3
    assert int(log["rattlers"]) == 0


def test_residual_forces(jammed):
    """The packing is mechanically balanced to double precision."""
    atoms, log, ref = jammed["atoms"], jammed["log"], jammed["ref"]
    forces = atoms.get_forces()
    assert np.linalg.norm(forces, axis=1).max() < 1e-14        # measured 2.8e-15
    assert np.linalg.norm(ref["forces"], axis=1).max() < 1e-14  # measured 4.4e-15
    assert log["max_gradient"] < 1e-17
    np.testing.assert_array_equal(forces[:, 2], 0.0)
    # Newton's third law: the total force vanishes to round-off
    assert np.abs(forces.sum(axis=0)).max() < 1e-16

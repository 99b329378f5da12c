"""Jammed packings, quasistatic shear and the jamming scaling of O'Hern et al. (2003)."""
import numpy as np
import pytest

from ase_granular import GranularCalculator, random_packing
from ase_granular.analysis import (cell_area, contact_network, isostatic_coordination,
                                   pressure, shear_stress)
from ase_granular.backbone import find_rattlers
from ase_granular.io import read_records
from ase_granular.jamming import jam, jamming_scaling, pressure_series
from ase_granular.optimize import relax
from ase_granular.cell import box_flipped_cell
from ase_granular.shear import default_fmax, first_contact_change, quasistatic_shear


def packing(n, phi=0.86, seed=0, alpha=2.0):
    atoms = random_packing(n, phi, seed=seed)
    atoms.calc = GranularCalculator(alpha=alpha)
    return atoms


@pytest.fixture(scope="module")
def jammed32():
    atoms = packing(32, seed=4)
    jam(atoms, 1e-2)
    return atoms


def brute_force_pairs(atoms):
    """Contacting pairs (i <= j) by checking all images, then rattlers removed."""
    H = box_flipped_cell(atoms.cell.array[:2, :2])
    r = atoms.arrays["radius"]
    x = atoms.positions[:, :2]
    shifts = np.array([a * H[0] + b * H[1] for a in range(-2, 3) for b in range(-2, 3)])
    D = x[None, :, None, :] + shifts[None, None] - x[:, None, None, :]
    d = np.linalg.norm(D, axis=-1)
    touching = d < (r[:, None] + r[None, :])[..., None]
    touching &= d > 0  # not a disc with itself
    i, j, _ = np.nonzero(touching)
    keep = i <= j  # each i < j once; i == j contacts come in +-S pairs
    i, j = i[keep], j[keep]
    rattler = find_rattlers(i, j, len(atoms))
    return {(a, b) for a, b in zip(i.tolist(), j.tolist()) if not (rattler[a] or rattler[b])}


# ------------------------------------------------------------------ jamming
@pytest.mark.parametrize("target", [1e-3, 1e-6])
def test_jammed_packing_is_mechanically_stable(target):
    atoms = packing(48, seed=1)
    result = jam(atoms, target)
    forces = atoms.get_forces()
    assert np.linalg.norm(forces, axis=1).max() < result["fmax_tolerance"]
    assert result["fmax_tolerance"] == pytest.approx(1e-4 * target * 2 * atoms.arrays["radius"].mean())
    assert abs(pressure(atoms) / target - 1) < 1e-2
    # at least isostatic: N_c >= 2 (N' - 1) + 1 between the non-rattlers
    n_stable = 48 - result["n_rattlers"]
    assert result["Z_stable"] >= isostatic_coordination(n_stable) - 1e-12
    # a minimum, not a saddle: kicked non-rattlers come back, contacts unchanged
    before = atoms.positions.copy()
    pairs = contact_network(atoms).pairs()
    kick = np.random.default_rng(0).normal(size=before.shape) * [1, 1, 0]
    atoms.positions = before + 1e-3 * target * kick
    relax(atoms, result["fmax_tolerance"])
    stable = ~result["rattlers"]
    moved = atoms.positions[stable] - before[stable]
    moved -= moved.mean(axis=0)  # a global translation costs nothing
    assert np.abs(moved).max() < 1e-2 * target
    assert contact_network(atoms).pairs() == pairs
    assert abs(pressure(atoms) / result["pressure"] - 1) < 1e-3


def test_jam_compresses_a_dilute_packing():
    atoms = packing(32, phi=0.5, seed=2)
    result = jam(atoms, 1e-3)
    assert 0.8 < result["phi"] < 0.88
    assert abs(result["pressure"] / 1e-3 - 1) < 1e-2


def test_jam_refuses_pressures_below_double_precision():
    with pytest.raises(ValueError, match="double-precision"):
        jam(packing(32), 1e-14)


def test_jamming_scaling_reproduces_ohern_2003():
    """phi_J ~ 0.84 and p ~ dphi**(alpha-1), E ~ dphi**alpha, dZ ~ dphi**(1/2).

    Small and fast (N = 64, 3 packings); the tolerances separate alpha = 2
    from 2.5 and a square root from a linear law.
    """
    pressures = np.geomspace(1e-1, 1e-7, 13)
    for alpha in (2.0, 2.5):
        series = [pressure_series(packing(64, phi=0.8, seed=s, alpha=alpha), pressures)
                  for s in range(3)]
        for results in series:
            assert np.all(np.diff([r["phi"] for r in results]) > 0)  # compressed step by step
        out = jamming_scaling(series)
        assert 0.83 < out["phi_J"].mean() < 0.85
        fits = out["fits"]
        assert fits["pressure"][0] == pytest.approx(alpha - 1, abs=0.1)
        assert fits["energy_per_disc"][0] == pytest.approx(alpha, abs=0.15)
        assert fits["dZ"][0] == pytest.approx(0.5, abs=0.25)


# ------------------------------------------------------------------ shear
def test_shear_records_agree_with_the_calculator(jammed32, tmp_path):
    atoms = jammed32.copy()
    atoms.calc = GranularCalculator()
    seen = []

    def check(record, atoms):
        s = atoms.get_stress()
        lz = atoms.cell[2, 2]
        seen.append((record["shear_stress"] == s[5] * lz,
                     record["pressure"] == -(s[0] + s[1]) / 2 * lz,
                     record["energy"] == atoms.get_potential_energy(),
                     record["strain"] == pytest.approx((atoms.cell[1, 0] - jammed32.cell[1, 0])
                                                       / atoms.cell[1, 1])))

    path = tmp_path / "shear.jsonl"
    records = quasistatic_shear(atoms, 0.03, 0.001, records=path, progress=False, callback=check)
    assert len(records) == 31 and all(all(flags) for flags in seen)
    assert read_records(path) == records
    # along an elastic stretch dE/dgamma = area * tau (the forces vanish)
    area = cell_area(atoms)
    errors = []
    for a, b in zip(records, records[1:]):
        if b["contacts_made"] == b["contacts_broken"] == 0:
            slope = (b["energy"] - a["energy"]) / (area * (b["strain"] - a["strain"]))
            errors.append(slope / (0.5 * (a["shear_stress"] + b["shear_stress"])) - 1)
    assert len(errors) >= 10
    assert np.median(np.abs(errors)) < 2e-3 and np.max(np.abs(errors)) < 0.05


def test_reported_contact_changes_are_real(jammed32):
    atoms = jammed32.copy()
    atoms.calc = GranularCalculator()
    pairs = []
    records = quasistatic_shear(atoms, 0.1, 0.005, progress=False,
                                callback=lambda r, a: pairs.append(brute_force_pairs(a)))
    changes = 0
    for n in range(1, len(records)):
        made, broken = pairs[n] - pairs[n - 1], pairs[n - 1] - pairs[n]
        assert (records[n]["contacts_made"], records[n]["contacts_broken"]) == (len(made), len(broken))
        changes += len(made) + len(broken)
    assert changes > 0


def test_first_contact_change_is_bracketed(jammed32):
    atoms = jammed32.copy()
    atoms.calc = GranularCalculator()
    fmax = default_fmax(atoms)
    event = first_contact_change(atoms, 0.01, 0.2, tolerance=1e-5, fmax=fmax)
    assert event is not None
    assert 0 < event["strain_after"] - event["strain_before"] <= 1e-5
    assert event["made"] or event["broken"]
    initial = brute_force_pairs(jammed32)
    assert brute_force_pairs(atoms) == (initial | event["made"]) - event["broken"] != initial
    # an independent run in small steps to just before the event keeps the initial contacts
    before = jammed32.copy()
    before.calc = GranularCalculator()
    strain = 0.95 * event["strain_before"]
    quasistatic_shear(before, strain, strain / 20, fmax=fmax, progress=False)
    assert brute_force_pairs(before) == initial


def test_shear_far_past_unit_strain(jammed32, tmp_path):
    atoms = jammed32.copy()
    atoms.calc = GranularCalculator()
    path = tmp_path / "long.csv"
    records = quasistatic_shear(atoms, 1.3, 0.02, records=path, progress=False)
    assert len(records) == 66 and records[-1]["strain"] == 1.3
    assert atoms.cell[1, 0] == pytest.approx(jammed32.cell[1, 0] + 1.3 * atoms.cell[1, 1])
    assert len(read_records(path)) == 66
    assert all(r["fmax"] < default_fmax(jammed32) for r in records)
    assert np.mean([r["shear_stress"] for r in records[10:]]) > 0  # flows forward
    # positions stay in the box-flipped cell, and the tilt e - 1 is the same state
    H = box_flipped_cell(atoms.cell.array[:2, :2])
    s = atoms.positions[:, :2] @ np.linalg.inv(H)
    assert s.min() >= 0 and s.max() <= 1
    flipped = atoms.copy()
    flipped.set_cell(atoms.cell.array - [[0, 0, 0], atoms.cell[0], [0, 0, 0]])
    flipped.calc = GranularCalculator()
    assert flipped.get_potential_energy() == pytest.approx(atoms.get_potential_energy(), rel=1e-12)
    assert shear_stress(flipped) == pytest.approx(shear_stress(atoms), rel=1e-10)


def test_interrupted_shear_keeps_its_records(jammed32, tmp_path):
    atoms = jammed32.copy()
    atoms.calc = GranularCalculator()
    path = tmp_path / "cut.csv"

    def stop(record, atoms):
        if record["step"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        quasistatic_shear(atoms, 0.1, 0.01, records=path, progress=False, callback=stop)
    assert [r["step"] for r in read_records(path)] == [0, 1, 2, 3]

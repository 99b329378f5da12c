"""Jammed packings below the double-precision floor: ``jam(precision="double-double")`` and
the Newton refinement in double-double (``ase_granular.optimize.refine``)."""
import numpy as np
import pytest

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import contact_network, mean_diameter, pressure
from ase_granular.certificate import certify
from ase_granular.jamming import smallest_resolvable_pressure
from ase_granular.optimize.refine import STATUS, largest_force, refine


def _jammed(n=64, seed=4, p=1e-6):
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator()
    jam(atoms, p)
    return atoms


def test_refine_takes_a_double_minimum_to_the_double_double_floor():
    """From a packing jammed in double (forces ~1e-4 p d), two or three Newton iterations in
    double-double reach a force balance some ten orders below the double floor."""
    atoms = _jammed()
    p = pressure(atoms)
    d = mean_diameter(atoms)
    before = largest_force(atoms.get_forces())
    result = refine(atoms, 1e-14 * p * d)
    assert result.converged and result.message == "converged"
    assert result.iterations <= 4 and result.factorisations <= 4
    assert result.fmax < 1e-14 * p * d < 1e-6 * before
    assert largest_force(atoms.get_forces()) == result.fmax
    assert result.history[0] == pytest.approx(before, rel=1e-3)   # double-double vs double
    assert len(result.history) == result.iterations + 1
    lo = atoms.arrays["positions_lo"]
    assert np.all(np.abs(lo[:, :2]) <= 0.5 * np.spacing(np.abs(atoms.positions[:, :2])))
    assert abs(pressure(atoms) / p - 1.0) < 1e-3


def test_refine_refuses_bad_tolerances_and_reports_its_status():
    atoms = _jammed()
    for bad in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="fmax"):
            refine(atoms, bad)
    result = refine(atoms, 1e-300, max_iterations=2)
    assert result.status in (1, 2) and result.message in STATUS.values()
    assert not result.converged


@pytest.mark.parametrize("alpha", [2.0, 2.5])
def test_jam_below_the_double_floor(alpha):
    """A target four or more decades below the lowest pressure jam accepts in double:
    reached, with every force below 1e-10 p d (a force tolerance eleven orders below
    the double floor's), the contacts and overlaps decided in double-double."""
    atoms = random_packing(64, 0.84, seed=5)
    atoms.calc = GranularCalculator(alpha=alpha)
    floor = smallest_resolvable_pressure(atoms)
    target = 1e-12 if alpha == 2.0 else 1e-17
    assert target < 1e-3 * floor
    double = atoms.copy()
    double.calc = GranularCalculator(alpha=alpha)
    with pytest.raises(ValueError, match="raise the target"):
        jam(double, target)
    result = jam(atoms, target, precision="double-double", ftol=1e-10)
    d = mean_diameter(atoms)
    assert result["precision"] == "double-double"
    assert abs(pressure(atoms) / target - 1.0) <= 1e-2
    assert result["max_force"] < 1e-10 * target * d
    assert largest_force(atoms.get_forces()) == result["max_force"]
    assert result["certificate"] in ("jammed", "shear-unstable")
    certificate = certify(atoms, target)
    assert certificate.backbone.negative == 0 and certificate.backbone.zero == 0
    assert certificate.force_balance < 1e-7
    # p N^2 ~ 1e-9: the contact count is the fewest a stable packing of fixed shape has
    assert certificate.excess_contacts["fixed"] == 0
    network = contact_network(atoms)
    assert np.all(network.overlap > 0.0)
    # the overlaps are those of the contact law at this pressure, far below eps L
    typical = (target * d) ** (1.0 / (alpha - 1.0))
    assert 1e-3 * typical < np.median(network.overlap) < 1e3 * typical
    assert np.median(network.overlap) < 1e-2 * np.spacing(atoms.cell.array[0, 0]) * 1e12


def test_jam_refuses_an_unknown_precision_and_a_free_cell_in_double_double():
    atoms = random_packing(16, 0.84, seed=1)
    atoms.calc = GranularCalculator()
    with pytest.raises(ValueError, match="precision"):
        jam(atoms, 1e-3, precision="quad")
    with pytest.raises(ValueError, match="fixed cell"):
        jam(atoms, 1e-3, precision="double-double", cell="free")

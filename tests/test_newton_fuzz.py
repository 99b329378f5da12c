"""Property-based: Newton from random starts, at fixed cell and at fixed pressure, against FIRE.

From one random start the two minimisers may end in different minima, so the
comparison is what both must share: Newton converges (where FIRE does), to a
true minimum (forces below fmax, the pinned backbone Hessian positive
definite, at fixed pressure the cell's generalised force below fmax and the
pressure asked for), and where the two end with the same backbone contact
network they are in the same basin and have the same energy (enthalpy).
"""
import numpy as np
from helpers import FUZZ_SCALE
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ase_granular import GranularCalculator, random_packing
from ase_granular.optimize import FIRE, Newton, fire_parameters

from test_newton import assert_true_minimum, backbone_pairs, enthalpy, pressure_of, with_calc

FMAX = 1e-10


def start(n, phi, seed, alpha):
    atoms = random_packing(n, phi, seed=seed)
    atoms.calc = GranularCalculator(alpha=alpha)
    return atoms


@settings(derandomize=True, deadline=None, database=None, max_examples=FUZZ_SCALE * 25,
          suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(12, 48), phi=st.floats(0.86, 0.95), seed=st.integers(0, 2 ** 20),
       alpha=st.sampled_from([2.0, 2.5]))
def test_fixed_cell_newton_reaches_a_true_minimum_as_fire(n, phi, seed, alpha):
    atoms = start(n, phi, seed, alpha)
    fire = with_calc(atoms, alpha)
    assert FIRE(fire, logfile=None, **fire_parameters(fire)).run(fmax=FMAX, steps=10 ** 6)
    opt = Newton(atoms, logfile=None)
    assert opt.run(fmax=FMAX, steps=1000), opt.failures
    assert_true_minimum(atoms, FMAX)
    if backbone_pairs(atoms) == backbone_pairs(fire):
        assert abs(atoms.get_potential_energy() / fire.get_potential_energy() - 1) < 1e-8


@settings(derandomize=True, deadline=None, database=None, max_examples=FUZZ_SCALE * 20,
          suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(12, 40), phi=st.floats(0.8, 0.95), seed=st.integers(0, 2 ** 20),
       log_p=st.floats(-4.0, -2.0), alpha=st.sampled_from([2.0, 2.5]))
def test_fixed_pressure_newton_reaches_a_true_minimum_as_fire(n, phi, seed, log_p, alpha):
    p = 10.0 ** log_p
    atoms = start(n, phi, seed, alpha)
    fire = with_calc(atoms, alpha)
    assert FIRE(fire, logfile=None, pressure=p).run(fmax=FMAX, steps=4 * 10 ** 6)
    opt = Newton(atoms, logfile=None, pressure=p)
    assert opt.run(fmax=FMAX, steps=1000), opt.failures
    assert opt._cell_residual()[1] < FMAX
    area = abs(np.linalg.det(atoms.cell.array[:2, :2]))
    assert abs(pressure_of(atoms) - p) < FMAX * n / area
    assert_true_minimum(atoms, FMAX)
    if backbone_pairs(atoms) == backbone_pairs(fire):
        assert abs(enthalpy(atoms, p) / enthalpy(fire, p) - 1) < 1e-8

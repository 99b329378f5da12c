"""Forces and stress are the derivatives of the energy (central finite differences)."""
import numpy as np
import pytest
from ase.calculators.fd import calculate_numerical_forces

from ase_granular import GranularCalculator, random_packing


@pytest.mark.parametrize("alpha", [2.0, 2.5, 3.3])
@pytest.mark.parametrize("n,phi,tilt", [(32, 1.0, 0.2), (3, 1.6, -4.6), (24, 0.95, 31.0)])
def test_forces_are_minus_energy_gradient(n, phi, tilt, alpha):
    atoms = random_packing(n, phi, tilt=tilt, seed=n)
    atoms.calc = GranularCalculator(alpha=alpha)
    forces = atoms.get_forces()
    numeric = calculate_numerical_forces(atoms, eps=1e-6)
    assert np.abs(forces).max() > 0.01
    err = np.abs(forces - numeric).max() / np.abs(forces).max()
    assert err < 1e-7, err


def numerical_in_plane_stress(atoms, eps=1e-6):
    """Central differences of E under symmetric in-plane strains, divided by V.

    (ASE's calculate_numerical_stress also strains yz and xz, which tilts the
    cell out of the plane; the calculator rightly refuses such cells.)
    Returns Voigt [xx, yy, 0, 0, 0, xy].
    """
    cell = atoms.cell.array.copy()
    out = np.zeros(6)
    for voigt, (a, b) in ((0, (0, 0)), (1, (1, 1)), (5, (0, 1))):
        energies = []
        for sign in (1, -1):
            strain = np.eye(3)
            strain[a, b] += 0.5 * sign * eps
            strain[b, a] += 0.5 * sign * eps
            probe = atoms.copy()
            probe.set_cell(cell @ strain, scale_atoms=True)
            probe.calc = GranularCalculator(**atoms.calc.parameters)
            energies.append(probe.get_potential_energy())
        out[voigt] = (energies[0] - energies[1]) / (2 * eps * atoms.get_volume())
    return out


@pytest.mark.parametrize("alpha", [2.0, 2.5, 3.3])
@pytest.mark.parametrize("n,phi,tilt", [(32, 1.0, 0.2), (3, 1.6, -4.6), (24, 0.95, 31.0)])
def test_stress_is_strain_derivative_of_energy(n, phi, tilt, alpha):
    atoms = random_packing(n, phi, tilt=tilt, seed=n, lz=2.0)
    atoms.calc = GranularCalculator(alpha=alpha)
    stress = atoms.get_stress()
    numeric = numerical_in_plane_stress(atoms)
    assert stress[0] < 0 and stress[1] < 0          # compressed packings
    assert np.all(stress[2:5] == 0.0)
    err = np.abs(stress - numeric).max() / np.abs(stress).max()
    assert err < 1e-7, err


def test_simple_shear_derivative_is_the_xy_stress():
    """dE/dgamma of x -> x + gamma y (the tilt, as a shear workflow applies it) = V s_xy."""
    atoms = random_packing(64, 0.95, tilt=0.3, seed=9, lz=1.5)
    atoms.calc = GranularCalculator(alpha=2.5)
    sxy = atoms.get_stress()[5]
    h = 1e-6

    def energy_at(gamma):
        a = atoms.copy()
        cell = a.cell.array.copy()
        cell[1, 0] += gamma * cell[1, 1]
        a.set_cell(cell, scale_atoms=True)
        a.calc = GranularCalculator(alpha=2.5)
        return a.get_potential_energy()

    slope = (energy_at(h) - energy_at(-h)) / (2 * h)
    assert abs(sxy) > 1e-4
    assert slope / atoms.get_volume() == pytest.approx(sxy, rel=1e-7)


def test_per_disc_values_sum_to_totals():
    atoms = random_packing(64, 1.1, tilt=-0.4, seed=3)
    atoms.calc = GranularCalculator(alpha=2.5)
    assert atoms.get_potential_energies().sum() == pytest.approx(atoms.get_potential_energy(),
                                                                 rel=1e-13)
    np.testing.assert_allclose(atoms.get_stresses().sum(axis=0), atoms.get_stress(),
                               rtol=1e-12, atol=1e-15)

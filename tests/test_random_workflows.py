"""Random sequences of what a user does to an Atoms, each step checked against brute force.

Every system draws its own size (down to one disc with only self-images),
packing fraction, tilt, exponent, skin and cell height; every step applies one
random operation (moves of every size, single-disc jumps, shear, box flips,
strain, wrapping, lattice-vector image shifts, a radius changed in place,
z moved, a few steps of either FIRE, or nothing) and then asks for a random
set of properties, in a random order, through ASE.  Whatever path the
calculator takes (list reused, updated for a new cell, rebuilt, anticipated
properties computed early), the answers must be the brute-force ones.
"""
import numpy as np
import pytest
from helpers import assert_matches, reference_of

from ase_granular import GranularCalculator, random_packing
from ase_granular.optimize import FIRE

GETTERS = {"energy": "get_potential_energy", "forces": "get_forces", "stress": "get_stress",
           "energies": "get_potential_energies", "stresses": "get_stresses"}


def random_operation(atoms, rng):
    """Apply one random change to ``atoms`` (in place); return its name."""
    n = len(atoms)
    cell = atoms.cell.array.copy()
    kind = rng.random()
    if kind < 0.30:
        scale = rng.choice([1e-9, 1e-4, 1e-2, 5e-2])
        atoms.positions[:, :2] += rng.normal(scale=scale, size=(n, 2))
        return "move"
    if kind < 0.37:
        atoms.positions[rng.integers(n), :2] += rng.normal(scale=3.0, size=2)
        return "jump"
    if kind < 0.47:
        cell[1, 0] += rng.normal(scale=0.02) * cell[1, 1]
        atoms.set_cell(cell, scale_atoms=True)
        return "shear"
    if kind < 0.52:
        cell[1, 0] += rng.choice([-2, -1, 1, 2]) * cell[0, 0]
        atoms.set_cell(cell)
        return "flip"
    if kind < 0.57:
        stretch = 1 + rng.normal(scale=0.01, size=2)
        cell[0, :2] *= stretch[0]
        cell[1, :2] *= stretch[1]
        atoms.set_cell(cell, scale_atoms=True)
        return "strain"
    if kind < 0.62:
        atoms.wrap()
        return "wrap"
    if kind < 0.67:
        picked = rng.random(n) < 0.5
        m = rng.integers(-3, 4, size=(int(picked.sum()), 2))
        atoms.positions[picked] += m[:, :1] * cell[0] + m[:, 1:] * cell[1]
        return "images"
    if kind < 0.70:
        atoms.arrays["radius"][rng.integers(n)] *= rng.uniform(0.9, 1.1)
        return "radius"
    if kind < 0.75:
        FIRE(atoms, logfile=None).run(fmax=1e-6, steps=int(rng.integers(1, 30)))
        return "fire"
    if kind < 0.78:
        FIRE(atoms, logfile=None, pressure=float(rng.uniform(1e-3, 0.1))).run(
            fmax=1e-6, steps=int(rng.integers(1, 30)))
        return "fire at fixed pressure"
    if kind < 0.82:
        atoms.positions[:, 2] = rng.normal(size=n)
        return "z"
    return "nothing"


@pytest.mark.parametrize("seed", range(12))
def test_random_workflow(seed):
    rng = np.random.default_rng(1000 + seed)
    n = int(rng.choice([1, 2, 3, 5, 8, 20, 64]))
    phi = float(rng.uniform(0.5, 1.3 if n < 10 else 1.0))
    alpha = float(rng.choice([1.5, 2.0, 2.5, 3.0]))
    skin = None if rng.random() < 0.5 else float(rng.uniform(0.0, 0.8))
    atoms = random_packing(n, phi, tilt=float(rng.uniform(-2, 2)), seed=seed)
    if rng.random() < 0.3:
        atoms.cell[2, 2] = rng.uniform(0.1, 10.0)
    atoms.calc = GranularCalculator(alpha=alpha, skin=skin)
    done = []
    for _ in range(40):
        done.append(random_operation(atoms, rng))
        names = list(rng.choice(list(GETTERS), size=rng.integers(1, 6), replace=False))
        got = {name: getattr(atoms, GETTERS[name])() for name in names}
        try:
            assert_matches(got, reference_of(atoms, alpha=alpha), rtol=1e-11, atol=1e-13,
                           names=names)
        except AssertionError as error:
            raise AssertionError(f"after {done[-3:]}: {error}") from None

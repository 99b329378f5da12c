"""The benchmark system and small helpers shared by every section.

The system is the one the peers were measured on (/work/shared/peers): 2D
bidisperse discs (radii 0.5 and 0.7, half each), packing fraction 0.90,
cell tilt 0.1, k = 1, alpha = 2, uniformly random centres.
"""
import sys
from pathlib import Path

import numpy as np

from ase_granular import GranularCalculator, random_packing
from ase_granular.optimize import FIRE

PHI = 0.90
TILT = 0.1
SEED = 12345
K, ALPHA = 1.0, 2.0
DEFAULT_SKIN_FRACTION = 0.2     # the package default: skin = 0.2 * mean diameter
TESTS = Path(__file__).resolve().parent.parent / "tests"


def packing(n, seed=SEED, tilt=TILT):
    """``random_packing(n, 0.90, tilt=0.1)`` without a calculator."""
    return random_packing(n, PHI, tilt=tilt, seed=seed)


def with_calculator(atoms, **kwargs):
    """A copy of ``atoms`` with its own fresh GranularCalculator(k=1, alpha=2, **kwargs)."""
    out = atoms.copy()
    out.calc = GranularCalculator(k=K, alpha=ALPHA, **kwargs)
    return out


def mean_diameter(atoms):
    return 2.0 * float(atoms.arrays["radius"].mean())


def default_skin(atoms):
    """The package's default skin in length units (0.2 times the mean diameter)."""
    return DEFAULT_SKIN_FRACTION * mean_diameter(atoms)


def jiggled(positions, scale, seed=0):
    """A copy of ``positions`` moved in-plane by Gaussian noise of width ``scale``."""
    out = np.array(positions, dtype=float)
    out[:, :2] += np.random.default_rng(seed).normal(scale=scale, size=(len(out), 2))
    return out


class Alternate:
    """Untimed position change before each call: write ``frames[i % len]`` into an array.

    ``target`` is the array written in place (``atoms.arrays['positions']``
    for calls through ASE, or a plain array for the numpy baseline), so the
    calculator sees new positions at every call while staying inside the
    reuse bound of its neighbour list.
    """

    def __init__(self, target, frames):
        self.target = target
        self.frames = frames

    def __call__(self, i):
        self.target[...] = self.frames[i % len(self.frames)]


def positions_frames(atoms, count=2, scale_fraction=1e-4):
    """``count`` position sets near ``atoms``' (moves of ~1e-4 mean diameter)."""
    scale = scale_fraction * mean_diameter(atoms)
    return [jiggled(atoms.positions, scale, seed=s) for s in range(count)]


def pressure(atoms):
    """2D pressure (energy per area) from ASE's stress: ``-(s_xx + s_yy) / 2 * Lz``."""
    s = atoms.get_stress()
    return -0.5 * (s[0] + s[1]) * abs(atoms.cell.array[2, 2])


def relax(atoms, fmax, steps=200_000):
    """Minimise at fixed cell with ase_granular.optimize.FIRE; return the step count."""
    opt = FIRE(atoms, logfile=None)
    opt.run(fmax=fmax, steps=steps)
    return opt.nsteps


def shear_step(atoms, strain):
    """Simple shear by ``strain``: tilt += strain * height, positions follow affinely."""
    cell = atoms.cell.array.copy()
    cell[1, 0] += strain * cell[1, 1]
    atoms.set_cell(cell, scale_atoms=True)


def brute_force():
    """tests/reference.py ``brute_force`` (O(N^2) numpy, independent of the package)."""
    if str(TESTS) not in sys.path:
        sys.path.insert(0, str(TESTS))
    from reference import brute_force as bf
    return bf


def warm_up():
    """Run every compiled path once on a tiny system so no timing includes compilation."""
    atoms = with_calculator(packing(64, seed=1))
    atoms.get_potential_energy()
    for ask in (atoms.get_potential_energy, atoms.get_forces, atoms.get_stress,
                atoms.get_potential_energies, atoms.get_stresses):
        atoms.positions[0, 0] += 1e-9
        ask()
    relax(atoms, fmax=1e-3, steps=50)

"""The benchmark systems and the small helpers every study shares.

Two kinds of system:

- the one the peers (matscipy, JAX-MD, LAMMPS) were measured on: 2D bidisperse
  discs (radii 0.5 and 0.7, half each), packing fraction 0.90, cell tilt
  0.1, k = 1, alpha = 2, uniformly random centres (:func:`packing`);
- the peer workflows' jammed packing (:func:`jammed`):
  ``random_packing(n, 0.84, seed)``, ``jam(atoms, pressure)`` with the
  package FIRE, then FIRE to max|F_i| < 1e-12 (:data:`FMAX`) and the
  positions wrapped into the cell; every Newton and AQS study starts there.

The physics (mean diameter, pressure, relaxation, shear) is the package's:
``ase_granular.analysis``, ``ase_granular.relax``, ``ase_granular.cell`` (the shear).
The relaxations of the per-call, FIRE, skin and accuracy sections are
``relax(atoms, fmax, optimizer_kwargs={})``: the package FIRE with its
default time steps, as those sections were measured.
"""
import functools
import importlib.util
from pathlib import Path

import numpy as np

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import mean_diameter
from ase_granular.cell import wrap_positions
from ase_granular.optimize import FIRE, fire_parameters

PHI = 0.90
TILT = 0.1
SEED = 12345
K, ALPHA = 1.0, 2.0
DEFAULT_SKIN_FRACTION = 0.2     # the package default: skin = 0.2 * mean diameter
FMAX = 1e-12                    # the Newton and AQS studies' tolerance: max|F_i| < 1e-12
TESTS = Path(__file__).resolve().parent.parent / "tests"


# ------------------------------------------------------------------ the peers' system
def packing(n, seed=SEED, tilt=TILT):
    """``random_packing(n, 0.90, tilt=0.1)`` without a calculator."""
    return random_packing(n, PHI, tilt=tilt, seed=seed)


def with_calculator(atoms, **kwargs):
    """A copy of ``atoms`` with its own fresh GranularCalculator(k=1, alpha=2, **kwargs)."""
    out = atoms.copy()
    out.calc = GranularCalculator(k=K, alpha=ALPHA, **kwargs)
    return out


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


@functools.lru_cache(maxsize=1)
def brute_force():
    """tests/reference.py ``brute_force`` (O(N^2) numpy, independent of the package)."""
    spec = importlib.util.spec_from_file_location("reference", TESTS / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.brute_force


def warm_up():
    """Run every compiled path once on a tiny system so no timing includes compilation."""
    atoms = with_calculator(packing(64, seed=1))
    atoms.get_potential_energy()
    for ask in (atoms.get_potential_energy, atoms.get_forces, atoms.get_stress,
                atoms.get_potential_energies, atoms.get_stresses):
        atoms.positions[0, 0] += 1e-9
        ask()
    FIRE(atoms, logfile=None).run(fmax=1e-3, steps=50)


# ------------------------------------------------------------------ jammed packings
def largest_force(atoms):
    f = atoms.get_forces()
    return float(np.sqrt(np.einsum("ij,ij->i", f, f).max()))


def copy_of(atoms):
    """A copy of ``atoms`` with a fresh calculator of the same k and alpha."""
    out = atoms.copy()
    out.calc = GranularCalculator(k=atoms.calc.parameters["k"],
                                  alpha=atoms.calc.parameters["alpha"])
    return out


def jammed(n, seed=7, pressure=1e-3, alpha=2.0):
    """The peer workflows' jammed packing (see the module docstring)."""
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator(alpha=alpha)
    jam(atoms, pressure)
    assert FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=FMAX, steps=10**7)
    wrap_positions(atoms)
    return atoms


def prerelaxed_random(n, seed=20251101):
    """The peer workflows' random start (phi = 0.88) relaxed by FIRE to max|F| < 1e-4."""
    atoms = random_packing(n, 0.88, seed=seed)
    atoms.calc = GranularCalculator()
    assert FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=1e-4, steps=10**7)
    return atoms

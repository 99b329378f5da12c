"""Initial configurations: random bidisperse packings."""
import numbers

import numpy as np
from ase import Atoms


def check_packing_arguments(n, phi, *, ratio=1.4, radius=0.5, lz=1.0, tilt=0.0, seed=None):
    """Refuse what :func:`random_packing` refuses, with its ValueError, before any work."""
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    for name, value in (("phi", phi), ("ratio", ratio), ("radius", radius), ("lz", lz)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive and finite, got {value!r}")
    if not np.isfinite(tilt):
        raise ValueError(f"tilt must be finite, got {tilt!r}")
    if isinstance(seed, (bool, np.bool_)) or (isinstance(seed, numbers.Integral) and seed < 0):
        raise ValueError(f"seed must be a non-negative integer (or None, or a numpy "
                         f"Generator), got {seed!r}")


def random_packing(n: int, phi: float, *, ratio: float = 1.4, radius: float = 0.5,
                   tilt: float = 0.0, lz: float = 1.0, seed=None) -> Atoms:
    """Uniformly random disc centres in a square (optionally sheared) cell.

    Parameters
    ----------
    n : int
        Number of discs; the first ``ceil(n/2)`` are small.
    phi : float
        Packing fraction ``sum(pi r^2) / L^2`` that sizes the cell.
    ratio : float
        Radius of the large discs over that of the small ones.
    radius : float
        Radius of the small discs (length).
    tilt : float
        The cell is ``[[L, 0, 0], [tilt L, L, 0], [0, 0, lz]]``.
    lz : float
        Thickness of the cell (ASE divides the stress by ``area * lz``).
    seed : int >= 0, numpy Generator or seed, optional

    Returns
    -------
    ase.Atoms
        With ``arrays['radius']``, ``pbc = (True, True, False)``, symbols
        'X' and all z at ``lz / 2``.
    """
    check_packing_arguments(n, phi, ratio=ratio, radius=radius, lz=lz, tilt=tilt, seed=seed)
    n_small = (n + 1) // 2
    radii = np.full(n, float(radius))
    radii[n_small:] *= ratio
    side = np.sqrt(np.pi * np.sum(radii ** 2) / phi)
    cell = np.array([[side, 0.0, 0.0], [tilt * side, side, 0.0], [0.0, 0.0, lz]])
    rng = np.random.default_rng(seed)
    positions = np.full((n, 3), 0.5 * lz)
    positions[:, :2] = rng.random((n, 2)) @ cell[:2, :2]
    atoms = Atoms(numbers=np.zeros(n, dtype=int), positions=positions, cell=cell,
                  pbc=(True, True, False))
    atoms.arrays["radius"] = radii
    return atoms

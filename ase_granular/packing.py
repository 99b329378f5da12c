"""Initial configurations: random bidisperse packings."""
import numpy as np
from ase import Atoms


def random_packing(n, phi, *, ratio=1.4, radius=0.5, tilt=0.0, lz=1.0, seed=None):
    """Uniformly random disc centres in a square (optionally sheared) cell.

    Half the discs (the first ``ceil(n/2)``) have radius ``radius`` and the
    rest ``ratio * radius``.  The cell ``[[L, 0, 0], [tilt L, L, 0], [0, 0, lz]]``
    is sized so that the packing fraction ``sum(pi r^2) / L^2`` is ``phi``.
    Returns an Atoms with ``arrays['radius']``, ``pbc = (True, True, False)``,
    symbols 'X' and all z at ``lz / 2``.
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    for name, value in (("phi", phi), ("ratio", ratio), ("radius", radius), ("lz", lz)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive and finite, got {value!r}")
    if not np.isfinite(tilt):
        raise ValueError(f"tilt must be finite, got {tilt!r}")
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

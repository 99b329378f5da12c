"""Strategies (4) and (5) of the speed-versus-error study: float64 and float32 kernels.

Both take the calculator's neighbour list, built and reused exactly as in
strategy 2 (in float64), through ``GranularCalculator.kernel_arguments``,
and skip ASE's property calls, so they differ from each other only in the
precision of the pair arithmetic:

- ``kernel64``: ``kernels.energy_forces_stress`` on that list (the package's
  kernel, called directly);
- ``float32``: the same loops with the positions of the discs (at their list
  images), the image vectors, the radii and the force array in float32:
  pair vectors, distances, overlaps and forces in single precision, the
  energy and the virial summed in float64.  The positions are converted at
  every call (part of the timed call).

A float32 pair vector ``x_j - x_i`` has an absolute error of about
``2**-24 |x|``, ``|x|`` up to the cell size, against an overlap that may be
1e-3 diameters or less near jamming: this row shows what that costs.
"""
import numba
import numpy as np

from ase_granular import kernels
from ase_granular.kernels import inner_count

from systems import ALPHA, K, with_calculator

_jit = numba.njit(cache=True, fastmath=False, boundscheck=False)
F32 = np.float32


@numba.njit(cache=True, inline="always")
def _pair32(dx, dy, sigma, k, alpha):
    """``(alpha * e, |f| / |D|)`` in float32, as kernels._pair_terms (alpha = 2 or 2.5)."""
    d = np.sqrt(dx * dx + dy * dy)
    delta = max(sigma - d, F32(0.0))
    fmag = k * delta if alpha == 2.0 else k * delta * np.sqrt(delta)
    return fmag * delta, (fmag / d if d > F32(0.0) else F32(0.0))


@numba.njit(cache=True, inline="always")
def _loop32(lo, hi, shifted, pi, pj, image, offsets, x, radii, k, alpha, f):
    e = 0.0
    oxx = oyy = oxy = 0.0
    for p in range(lo, hi):
        i = pi[p]
        j = pj[p]
        dx = x[j, 0] - x[i, 0]
        dy = x[j, 1] - x[i, 1]
        if shifted:
            dx += offsets[image[p], 0]
            dy += offsets[image[p], 1]
        ea, c = _pair32(dx, dy, radii[i] + radii[j], k, alpha)
        e += ea
        fx = c * dx
        fy = c * dy
        f[j, 0] += fx
        f[j, 1] += fy
        f[i, 0] -= fx
        f[i, 1] -= fy
        if shifted:
            oxx += offsets[image[p], 0] * fx
            oyy += offsets[image[p], 1] * fy
            oxy += offsets[image[p], 0] * fy
    return e, oxx, oyy, oxy


@_jit
def energy_forces_stress32(pi, pj, image, offsets, x, radii, k, alpha, rank, volume):
    """As kernels.energy_forces_stress, the pair arithmetic in float32 (inputs float32)."""
    n = rank.shape[0]
    f = np.zeros((n, 2), dtype=np.float32)
    ka, aa = F32(k), F32(alpha)
    inner = inner_count(image, offsets)
    e0, _, _, _ = _loop32(0, inner, False, pi, pj, image, offsets, x, radii, ka, aa, f)
    e1, oxx, oyy, oxy = _loop32(inner, pi.shape[0], True, pi, pj, image, offsets, x, radii,
                                ka, aa, f)
    wxx = wyy = wxy = 0.0
    for q in range(n):
        wxx += x[q, 0] * f[q, 0]
        wyy += x[q, 1] * f[q, 1]
        wxy += x[q, 0] * f[q, 1]
    stress = np.zeros(6)
    stress[0] = -(wxx + oxx) / volume
    stress[1] = -(wyy + oyy) / volume
    stress[5] = -(wxy + oxy) / volume
    out = np.zeros((n, 3))
    for u in range(n):
        out[u, 0] = f[rank[u], 0]
        out[u, 1] = f[rank[u], 1]
    return (e0 + e1) / alpha, out, stress


class Direct:
    """The calculator's list and geometry, then a kernel called directly (float64 or float32)."""

    def __init__(self, key, atoms0, single):
        self.key = key
        self.single = single
        self.atoms = with_calculator(atoms0)
        self.radii32 = None

    def load(self, positions, cell):
        self.atoms.arrays["positions"][...] = positions
        if not np.array_equal(self.atoms.cell.array, cell):
            self.atoms.set_cell(cell)

    def compute(self):
        calc = self.atoms.calc
        nl, geo = calc.kernel_arguments(self.atoms)
        volume = calc._state.volume
        if not self.single:
            e, f, s = kernels.energy_forces_stress(*nl.pairs(geo), K, ALPHA, nl.rank, volume)
            return f, s, e
        if self.radii32 is None or self.radii32[1] is not nl.radii:
            self.radii32 = (nl.radii.astype(np.float32), nl.radii)
        e, f, s = energy_forces_stress32(nl.pi, nl.pj, nl.image, geo.offsets.astype(np.float32),
                                         geo.x.astype(np.float32), self.radii32[0], K, ALPHA,
                                         nl.rank, volume)
        return f, s, e

    def contacts(self):
        nl, geo = self.atoms.calc.kernel_arguments(self.atoms)
        if not self.single:
            return int(kernels.overlapping(*nl.pairs(geo)).sum())
        return int(_overlapping32(nl.pi, nl.pj, nl.image, geo.offsets.astype(np.float32),
                                  geo.x.astype(np.float32), self.radii32[0]))

    @property
    def builds(self):
        nl = self.atoms.calc.neighbour_list
        return 0 if nl is None else nl.builds


@_jit
def _overlapping32(pi, pj, image, offsets, x, radii):
    """Overlapping entries counted in float32 (the contacts the float32 kernel sees)."""
    count = 0
    for p in range(pi.shape[0]):
        i, j, o = pi[p], pj[p], image[p]
        dx = x[j, 0] - x[i, 0] + offsets[o, 0]
        dy = x[j, 1] - x[i, 1] + offsets[o, 1]
        sigma = radii[i] + radii[j]
        count += dx * dx + dy * dy < sigma * sigma
    return count

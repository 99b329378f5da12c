"""The E+F+S kernel with the pair arithmetic in float32, for the speed-versus-error study.

The same loops as ``kernels.energy_forces_stress`` with the positions of
the discs (at their list images), the image vectors, the radii and the
force array in float32: pair vectors, distances, overlaps and forces in
single precision, the energy and the virial summed in float64.
``accuracy.Direct`` runs it on the calculator's list (built and reused in
float64): the calculator's :class:`~ase_granular.neighbours.PairView` with
``x_nc``, ``offset_sc`` and ``radius_n`` replaced by float32 copies
(``view._replace``), the positions and image vectors converted at every call.

A float32 pair vector ``x_j - x_i`` has an absolute error of about
``2**-24 |x|``, ``|x|`` up to the cell size, against an overlap that may be
1e-3 diameters or less near jamming: the study's float32 row shows what
that costs.
"""
import numba
import numpy as np

from ase_granular.kernels import forces_to_user_order, inner_count

_jit = numba.njit(cache=True, fastmath=False, boundscheck=False)
F32 = np.float32


@numba.njit(cache=True, inline="always")
def _pair32(dx, dy, sigma, k, alpha):
    """``(alpha * e, |f| / |D|)`` in float32, as the package's contact law (alpha = 2 or 2.5)."""
    d = np.sqrt(dx * dx + dy * dy)
    delta = max(sigma - d, F32(0.0))
    fmag = k * delta if alpha == 2.0 else k * delta * np.sqrt(delta)
    return fmag * delta, (fmag / d if d > F32(0.0) else F32(0.0))


@numba.njit(cache=True, inline="always")
def _loop32(lo, hi, shifted, view, k, alpha, f):
    e = 0.0
    oxx = oyy = oxy = 0.0
    i_p, j_p, image_p = view.i_p, view.j_p, view.image_p
    x, offsets, radii = view.x_nc, view.offset_sc, view.radius_n
    for p in range(lo, hi):
        i = i_p[p]
        j = j_p[p]
        dx = x[j, 0] - x[i, 0]
        dy = x[j, 1] - x[i, 1]
        if shifted:
            dx += offsets[image_p[p], 0]
            dy += offsets[image_p[p], 1]
        ea, c = _pair32(dx, dy, radii[i] + radii[j], k, alpha)
        e += ea
        fx = c * dx
        fy = c * dy
        f[j, 0] += fx
        f[j, 1] += fy
        f[i, 0] -= fx
        f[i, 1] -= fy
        if shifted:
            oxx += offsets[image_p[p], 0] * fx
            oyy += offsets[image_p[p], 1] * fy
            oxy += offsets[image_p[p], 0] * fy
    return e, oxx, oyy, oxy


@_jit
def energy_forces_stress32(view, volume):
    """As kernels.energy_forces_stress(view, volume), the pair arithmetic in float32.

    ``view`` is a PairView whose ``x_nc``, ``offset_sc`` and ``radius_n`` are float32.
    """
    n = view.rank_u.shape[0]
    f = np.zeros((n, 2), dtype=np.float32)
    ka, aa = F32(view.k), F32(view.alpha)
    inner = inner_count(view.image_p, view.offset_sc)
    e0, _, _, _ = _loop32(0, inner, False, view, ka, aa, f)
    e1, oxx, oyy, oxy = _loop32(inner, view.i_p.shape[0], True, view, ka, aa, f)
    x = view.x_nc
    wxx = wyy = wxy = 0.0
    for q in range(n):
        wxx += x[q, 0] * f[q, 0]
        wyy += x[q, 1] * f[q, 1]
        wxy += x[q, 0] * f[q, 1]
    stress = np.zeros(6)
    stress[0] = -(wxx + oxx) / volume
    stress[1] = -(wyy + oyy) / volume
    stress[5] = -(wxy + oxy) / volume
    return (e0 + e1) / view.alpha, forces_to_user_order(f, view.rank_u), stress

"""Compiled pair kernels (numba): one kernel per job, no Python fallback.

Every kernel walks a half list of pairs ``(i, j, S)`` and forms the pair vector
from fractional coordinates in the current cell ``B`` (rows are the lattice
vectors of the basis the list was built in):

    D = (s_j - s_i + S) @ B          (from disc i to the image S of disc j)

which is exact for any cell, however strained, so no minimum-image step is
needed.  For an overlapping pair, ``delta = r_i + r_j - |D| > 0``,

    energy  e = k delta**alpha / alpha
    force   f = k delta**(alpha - 1) D / |D|      (on j; -f on i)

and the virial ``W = sum D (x) f`` gives the stress ``-W / V``.

Two discs at exactly the same place (``|D| = 0``) keep their finite energy
``k sigma**alpha / alpha`` but get zero force and zero virial: the direction of
the repulsion is undefined there and zero is the symmetric element of the
(Clarke) sub-gradient.  Nothing here can produce NaN from finite input.
"""
import numba
import numpy as np

_jit = numba.njit(cache=True, fastmath=False, boundscheck=False, nogil=True)


@numba.njit(cache=True, inline="always")
def _force_magnitude(delta, k, alpha):
    """k delta**(alpha-1), with the common exponents done without pow()."""
    if alpha == 2.0:
        return k * delta
    if alpha == 2.5:
        return k * delta * np.sqrt(delta)
    return k * delta ** (alpha - 1.0)


@numba.njit(cache=True, inline="always")
def _distance(dx, dy, r2):
    """|D| from r2 = dx^2 + dy^2, accurate even where r2 is subnormal or underflows."""
    if r2 < 1e-200:  # |D| < 1e-100: r2 has lost digits, hypot has not
        return np.hypot(dx, dy)
    return np.sqrt(r2)


@numba.njit(cache=True, inline="always")
def _pair_vector(p, pi, pj, shifts, s, B):
    i = pi[p]
    j = pj[p]
    fx = s[j, 0] - s[i, 0] + shifts[p, 0]
    fy = s[j, 1] - s[i, 1] + shifts[p, 1]
    return i, j, fx * B[0, 0] + fy * B[1, 0], fx * B[0, 1] + fy * B[1, 1]


@_jit
def fractional_update(positions, B_inv, B, s_ref, s_out):
    """Fractional coordinates of the discs near their build-time images.

    ``s_out[i] = positions[i, :2] @ B_inv - n_i`` with ``n_i`` the integer
    that brings it next to ``s_ref[i]``: wrapping a disc or passing unwrapped
    coordinates does not count as motion.  Returns the largest squared
    non-affine displacement ``|(s_out - s_ref) @ B|**2``, or -1.0 if a
    position is not finite.
    """
    umax2 = 0.0
    for i in range(positions.shape[0]):
        x = positions[i, 0]
        y = positions[i, 1]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(positions[i, 2])):
            return -1.0
        sx = x * B_inv[0, 0] + y * B_inv[1, 0]
        sy = x * B_inv[0, 1] + y * B_inv[1, 1]
        sx -= np.rint(sx - s_ref[i, 0])
        sy -= np.rint(sy - s_ref[i, 1])
        s_out[i, 0] = sx
        s_out[i, 1] = sy
        dx = sx - s_ref[i, 0]
        dy = sy - s_ref[i, 1]
        ux = dx * B[0, 0] + dy * B[1, 0]
        uy = dx * B[0, 1] + dy * B[1, 1]
        u2 = ux * ux + uy * uy
        if u2 > umax2:
            umax2 = u2
    return umax2


@_jit
def energy(pi, pj, shifts, s, B, radii, k, alpha):
    """Total energy only."""
    e = 0.0
    for p in range(pi.shape[0]):
        i, j, dx, dy = _pair_vector(p, pi, pj, shifts, s, B)
        sigma = radii[i] + radii[j]
        r2 = dx * dx + dy * dy
        if r2 < sigma * sigma:
            delta = sigma - np.sqrt(r2)
            e += _force_magnitude(delta, k, alpha) * delta
    return e / alpha


@_jit
def energy_forces(pi, pj, shifts, s, B, radii, k, alpha, forces):
    """Total energy; forces (N x 3, z left untouched) are overwritten."""
    forces[:, :2] = 0.0
    e = 0.0
    for p in range(pi.shape[0]):
        i, j, dx, dy = _pair_vector(p, pi, pj, shifts, s, B)
        sigma = radii[i] + radii[j]
        r2 = dx * dx + dy * dy
        if r2 < sigma * sigma:
            d = _distance(dx, dy, r2)
            delta = sigma - d
            fmag = _force_magnitude(delta, k, alpha)
            e += fmag * delta
            if d > 0.0:
                c = fmag / d
                fx = c * dx
                fy = c * dy
                forces[j, 0] += fx
                forces[j, 1] += fy
                forces[i, 0] -= fx
                forces[i, 1] -= fy
    return e / alpha


@_jit
def energy_forces_virial(pi, pj, shifts, s, B, radii, k, alpha, forces, virial):
    """Total energy; forces and the 2x2 virial ``sum D (x) f`` are overwritten."""
    forces[:, :2] = 0.0
    e = 0.0
    wxx = 0.0
    wyy = 0.0
    wxy = 0.0
    for p in range(pi.shape[0]):
        i, j, dx, dy = _pair_vector(p, pi, pj, shifts, s, B)
        sigma = radii[i] + radii[j]
        r2 = dx * dx + dy * dy
        if r2 < sigma * sigma:
            d = _distance(dx, dy, r2)
            delta = sigma - d
            fmag = _force_magnitude(delta, k, alpha)
            e += fmag * delta
            if d > 0.0:
                c = fmag / d
                fx = c * dx
                fy = c * dy
                forces[j, 0] += fx
                forces[j, 1] += fy
                forces[i, 0] -= fx
                forces[i, 1] -= fy
                wxx += dx * fx
                wyy += dy * fy
                wxy += dx * fy
    virial[0, 0] = wxx
    virial[1, 1] = wyy
    virial[0, 1] = wxy
    virial[1, 0] = wxy
    return e / alpha


@_jit
def per_disc(pi, pj, shifts, s, B, radii, k, alpha, forces, energies, virials):
    """Everything, per disc: energies (N), forces (N x 3) and virials (N x 2 x 2).

    Each pair gives half its energy and half its virial to each of its discs,
    so the per-disc values sum to the totals.  Returns the total energy.
    """
    forces[:, :2] = 0.0
    energies[:] = 0.0
    virials[:] = 0.0
    for p in range(pi.shape[0]):
        i, j, dx, dy = _pair_vector(p, pi, pj, shifts, s, B)
        sigma = radii[i] + radii[j]
        r2 = dx * dx + dy * dy
        if r2 < sigma * sigma:
            d = _distance(dx, dy, r2)
            delta = sigma - d
            fmag = _force_magnitude(delta, k, alpha)
            half_e = 0.5 * fmag * delta / alpha
            energies[i] += half_e
            energies[j] += half_e
            if d > 0.0:
                c = fmag / d
                fx = c * dx
                fy = c * dy
                forces[j, 0] += fx
                forces[j, 1] += fy
                forces[i, 0] -= fx
                forces[i, 1] -= fy
                hxx = 0.5 * dx * fx
                hyy = 0.5 * dy * fy
                hxy = 0.5 * dx * fy
                virials[i, 0, 0] += hxx
                virials[j, 0, 0] += hxx
                virials[i, 1, 1] += hyy
                virials[j, 1, 1] += hyy
                virials[i, 0, 1] += hxy
                virials[i, 1, 0] += hxy
                virials[j, 0, 1] += hxy
                virials[j, 1, 0] += hxy
    return energies.sum()


@_jit
def contacts(pi, pj, shifts, s, B, radii):
    """Boolean mask over the list: which entries overlap (|D| < r_i + r_j)."""
    out = np.zeros(pi.shape[0], dtype=np.bool_)
    for p in range(pi.shape[0]):
        i, j, dx, dy = _pair_vector(p, pi, pj, shifts, s, B)
        sigma = radii[i] + radii[j]
        out[p] = dx * dx + dy * dy < sigma * sigma
    return out


@_jit
def arrays_equal(a, b):
    """Exact element-wise equality of two same-shape float arrays (early exit).

    NaN compares unequal, so a NaN input is always seen as a change.
    """
    fa = a.ravel()
    fb = b.ravel()
    if fa.shape[0] != fb.shape[0]:
        return False
    for n in range(fa.shape[0]):
        if fa[n] != fb[n]:
            return False
    return True

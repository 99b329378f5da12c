"""Independent brute-force reference: all ordered pairs, all overlapping images.

Plain numpy and nothing from ase_granular: no neighbour list, no lattice
reduction.  For every ordered pair (i, j) and every lattice vector
n1 a1 + n2 a2 (the self-term i = j, n = 0 excluded) the overlap is evaluated;
the energy is half the ordered sum, so each physical pair counts once.

The images are enumerated exactly: for a given n2 the overlapping n1 lie within
sigma / |a1| of the projection of the pair vector on a1, and n2 is bounded by
the distance between the lattice rows parallel to a1.

:func:`long_double_forces_virial` is the same sum (harmonic discs) in long
double, for the tests of round-off.
"""
import numpy as np


def brute_force(positions, cell, radii, k=1.0, alpha=2.0, wrap=True):
    """Return dict with energy, energies, forces (N x 3), stress (Voigt), stresses, contacts.

    ``wrap=False`` takes the positions as they are (the enumeration of images
    does not need them in the cell): exact for discs near the origin of a
    cell whose wrap would round them by the ulp of a long lattice vector.
    """
    positions = np.asarray(positions, dtype=float)
    cell = np.asarray(cell, dtype=float)
    radii = np.asarray(radii, dtype=float)
    n = len(positions)
    a1, a2 = cell[0, :2], cell[1, :2]
    H = cell[:2, :2]
    area = abs(np.linalg.det(H))
    volume = abs(np.linalg.det(cell))
    # wrap into the user's cell (a lattice translation of each disc)
    if wrap:
        s = positions[:, :2] @ np.linalg.inv(H)
        s -= np.floor(s)
        x = s @ H
    else:
        x = positions[:, :2].copy()
    sig_max = 2 * radii.max()
    len1 = np.linalg.norm(a1)
    row_gap = area / len1                     # distance between lines n2 = const
    normal = np.array([-a1[1], a1[0]]) / len1
    k2 = int(np.ceil((np.abs(x @ normal).max() * 2 + sig_max) / row_gap)) + 1
    k1 = int(np.ceil(sig_max / len1)) + 1

    energies = np.zeros(n)
    forces = np.zeros((n, 3))
    virials = np.zeros((n, 2, 2))
    contacts = 0
    for i in range(n):
        delta0 = x[None, :, :] - x[i]               # (1, n, 2) to every j
        sigma = radii[i] + radii                    # (n,)
        for n2 in range(-k2, k2 + 1):
            v = delta0[0] + n2 * a2                 # (n, 2)
            t = -(v @ a1) / (len1 * len1)
            base = np.rint(t).astype(int)
            for m in range(-k1, k1 + 1):
                n1 = base + m                       # (n,)
                D = v + n1[:, None] * a1
                d = np.sqrt(np.sum(D * D, axis=1))
                hit = d < sigma
                if n2 == 0:
                    hit &= ~((np.arange(n) == i) & (n1 == 0))
                if not hit.any():
                    continue
                dd, DD, sg = d[hit], D[hit], sigma[hit]
                delta = sg - dd
                energies[i] += 0.5 * np.sum(k * delta ** alpha / alpha)  # half of each ordered term
                contacts += hit.sum()
                with np.errstate(invalid="ignore", divide="ignore"):
                    unit = np.where(dd[:, None] > 0, DD / dd[:, None], 0.0)
                f_on_j = (k * delta ** (alpha - 1))[:, None] * unit
                forces[i, :2] -= f_on_j.sum(axis=0)
                # each ordered term holds half the pair; half of that to disc i
                virials[i] += 0.5 * np.einsum("pa,pb->ab", DD, f_on_j)
    # the ordered sum visits each pair twice: (i, j) and (j, i)
    stress3 = np.zeros((3, 3))
    stress3[:2, :2] = -virials.sum(axis=0) / volume
    stresses = np.zeros((n, 6))
    stresses[:, 0] = -virials[:, 0, 0] / volume
    stresses[:, 1] = -virials[:, 1, 1] / volume
    stresses[:, 5] = -virials[:, 0, 1] / volume
    stress = np.array([stress3[0, 0], stress3[1, 1], 0.0, 0.0, 0.0, stress3[0, 1]])
    return {"energy": energies.sum(), "energies": energies, "forces": forces,
            "stress": stress, "stresses": stresses, "contacts": contacts // 2}


def matscipy_contacts(positions, cell, radii):
    """Contacts found independently of ase_granular: matscipy's search on the reduced cell.

    The test oracle for the package's contact analysis (which reads the
    calculator's own list).  Returns ``(i, j, D)`` with ``i < j`` (self-image
    contacts once, ``i == j``), ``D`` the branch vector from ``i`` to the
    touching image of ``j``.  The lattice is reduced here by repeated
    Lagrange-Gauss steps in plain numpy.
    """
    from matscipy.neighbours import neighbour_list

    positions = np.asarray(positions, dtype=float)
    radii = np.asarray(radii, dtype=float)
    H = np.array(cell, dtype=float)[:2, :2]
    for _ in range(100):                          # Lagrange-Gauss reduction
        if H[1] @ H[1] < H[0] @ H[0]:
            H = H[::-1].copy()
        m = np.rint(H[0] @ H[1] / (H[0] @ H[0]))
        if m == 0:
            break
        H[1] -= m * H[0]
    s = positions[:, :2] @ np.linalg.inv(H)
    s -= np.floor(s)
    xyz = np.zeros((len(positions), 3))
    xyz[:, :2] = s @ H
    cell3 = np.zeros((3, 3))
    cell3[:2, :2] = H
    cell3[2, 2] = 1.0
    i, j, S, D, d = neighbour_list("ijSDd", positions=xyz, cell=cell3,
                                   pbc=[True, True, False], cutoff=radii)
    # each physical contact once: i < j, and of a self-image pair +S / -S the positive S
    keep = (i < j) | ((i == j) & ((S[:, 0] > 0) | ((S[:, 0] == 0) & (S[:, 1] > 0))))
    touching = keep & (d < radii[i] + radii[j])
    return i[touching], j[touching], D[touching, :2]


def exactly_reduced(H):
    """A Lagrange-Gauss reduced basis of the lattice of ``H`` (2x2 doubles), exactly.

    Rational arithmetic on the doubles as given (Python integers for the
    multipliers: no size limit), so the lattice is the one the doubles
    define, however skewed.  Returns a 2x2 nested list of Fractions; see
    :func:`as_array`.
    """
    from fractions import Fraction
    b = [[Fraction(float(x)) for x in row] for row in np.asarray(H, dtype=float)[:2, :2]]
    for _ in range(10000):
        n0 = b[0][0] ** 2 + b[0][1] ** 2
        if b[1][0] ** 2 + b[1][1] ** 2 < n0:
            b = [b[1], b[0]]
            n0 = b[0][0] ** 2 + b[0][1] ** 2
        m = round((b[0][0] * b[1][0] + b[0][1] * b[1][1]) / n0)
        if m == 0:
            return b
        b[1] = [b[1][0] - m * b[0][0], b[1][1] - m * b[0][1]]
    raise RuntimeError("no reduction in 10000 steps")


def as_array(fractions, dtype=float):
    """A nested list of Fractions as an array, each entry correctly rounded to ``dtype``."""
    return np.array([[dtype(x.numerator) / dtype(x.denominator) if dtype is not float
                      else float(x) for x in row] for row in fractions], dtype=dtype)


def ldl_matrix(arrays):
    """The dense matrix ``A`` of an ``L D L^T`` factor ``(Lp, Li, Lx, D, q)``
    (:mod:`ase_granular.ldl`: ``A[q][:, q] = L D L^T``), rebuilt by dense products."""
    Lp, Li, Lx, D, q = arrays
    size = len(D)
    L = np.eye(size)
    for j in range(size):
        L[Li[Lp[j]:Lp[j + 1]], j] = Lx[Lp[j]:Lp[j + 1]]
    A = np.empty((size, size))
    A[np.ix_(q, q)] = (L * D) @ L.T
    return A


LD = np.longdouble


def long_double_forces_virial(positions, cell, radii):
    """Forces (N x 2) and the virial ``[Wxx, Wyy, Wxy]`` with ``sum |D| |f|``, in long double."""
    a1, a2 = np.asarray(cell[0, :2], dtype=LD), np.asarray(cell[1, :2], dtype=LD)
    p = np.asarray(positions[:, :2], dtype=LD)
    H = np.array([a1, a2])
    p -= np.floor(p @ np.linalg.inv(H.astype(float)).astype(LD)) @ H   # wrap, in long double
    r = np.asarray(radii, dtype=LD)
    n = len(p)
    F = np.zeros((n, 2), dtype=LD)
    W = np.zeros(3, dtype=LD)
    scale = LD(0)
    sigma = r[:, None] + r[None, :]
    for n1 in range(-2, 3):
        for n2 in range(-2, 3):
            D = p[None, :, :] - p[:, None, :] + n1 * a1 + n2 * a2   # from i to image of j
            d = np.sqrt((D ** 2).sum(-1))
            if n1 == 0 and n2 == 0:
                d[np.arange(n), np.arange(n)] = np.inf
            delta = np.maximum(sigma - d, 0)
            f = (delta / d)[:, :, None] * D                 # on the image of j
            F -= f.sum(1)                                   # force on i
            # each pair twice (i -> j and j -> i)
            W += 0.5 * np.array([(D[..., 0] * f[..., 0]).sum(), (D[..., 1] * f[..., 1]).sum(),
                                 (D[..., 0] * f[..., 1]).sum()])
            with np.errstate(invalid="ignore"):   # the self-term: inf * 0
                scale += 0.5 * np.where(delta > 0, d * delta, 0).sum()
    return F, W, scale

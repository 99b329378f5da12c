"""Compiled pair kernels (numba): one kernel per job, no Python fallback.

Every kernel walks a half list of pairs ``(i, j, image)`` and forms the pair
vector from Cartesian positions in the current cell:

    D = x_j - x_i + offsets[image]      (from disc i to an image of disc j)

``x`` are the discs' in-plane positions, each at the periodic image nearest
where it was when the list was built, and ``offsets`` the Cartesian lattice
vectors ``S @ B`` of the list's distinct integer shifts ``S`` in the current
cell ``B`` (:class:`~ase_granular.neighbours.ListGeometry`).  This is exact for
any cell, however strained, so no minimum-image step is needed, and it costs
one add per coordinate: the lattice arithmetic is done once per disc
(:func:`place_discs`) and once per distinct shift, not once per pair.  The
entries of the zero shift (all but the few pairs across the boundary of the
list's cell) come first and skip even that add (:func:`inner_count`).

Discs are numbered internally in a spatial order (``order[k]`` is the user's
index of internal disc ``k``, ``rank[u]`` the internal number of user disc
``u``) so that the neighbours of a disc sit close to it in memory; kernels read
internal arrays and write per-disc results in the user's order.

For an overlapping pair, ``delta = r_i + r_j - |D| > 0``,

    energy  e = k delta**alpha / alpha
    force   f = k delta**(alpha - 1) D / |D|      (on j; -f on i)

and the virial ``W = sum D (x) f`` gives the stress ``-W / V`` (summed per disc
plus the image vectors of the boundary pairs: :func:`accumulate_forces_virial`).

Two discs at exactly the same place (``|D| = 0``) keep their finite energy
``k sigma**alpha / alpha`` but get zero force and zero virial: the direction of
the repulsion is undefined there and zero is the symmetric element of the
(Clarke) sub-gradient.  Nothing here can produce NaN from finite input.
Plain IEEE arithmetic (no fastmath): every kernel computes a pair's terms
with the same operations, so energy alone and energy with forces agree to
the last bit.
"""
import numba
import numpy as np

_jit = numba.njit(cache=True, fastmath=False, boundscheck=False, nogil=True)
_UP, _DOWN = 2.0 ** 600, 2.0 ** -600     # exact scalings for tiny pair vectors


@numba.njit(cache=True, inline="always")
def force_magnitude(delta, k, alpha):
    """k delta**(alpha-1), with the common exponents done without pow()."""
    if alpha == 2.0:
        return k * delta
    if alpha == 2.5:
        return k * delta * np.sqrt(delta)
    return k * delta ** (alpha - 1.0)


@numba.njit(cache=True, inline="always")
def pair_distance(dx, dy, r2):
    """|D| from r2 = dx^2 + dy^2, accurate even where r2 is subnormal or underflows.

    Below |D| ~ 1e-100, r2 has lost digits; there the components are scaled
    by 2**600 (exactly) first.  The branch is never taken in practice and,
    without a library call on it, costs nothing in the pair loop.
    """
    if r2 < 1e-200:
        ux = dx * _UP
        uy = dy * _UP
        return np.sqrt(ux * ux + uy * uy) * _DOWN
    return np.sqrt(r2)


@numba.njit(cache=True, inline="always")
def _pair_terms(dx, dy, sigma, k, alpha):
    """``(alpha * e, c)`` of one pair: its energy times alpha and ``|f| / |D|``.

    Both are 0 for a pair out of contact, and ``c`` is 0 for coincident discs.
    Branch-free in the common path: the contact test is about as likely to
    fail as to pass in a list with a skin, so a branch would often mispredict.
    """
    r2 = dx * dx + dy * dy
    d = pair_distance(dx, dy, r2)
    delta = max(sigma - d, 0.0)
    fmag = force_magnitude(delta, k, alpha)
    return fmag * delta, (fmag / d if d > 0.0 else 0.0)


@numba.njit(cache=True, inline="always")
def _add_pair_force(f, i, j, fx, fy):
    """Force (fx, fy) on disc j, its reaction on disc i."""
    f[j, 0] += fx
    f[j, 1] += fy
    f[i, 0] -= fx
    f[i, 1] -= fy


@numba.njit(cache=True, inline="always")
def pair_vector(p, pi, pj, image, offsets, x):
    """``(i, j, Dx, Dy)`` of list entry ``p``."""
    i = pi[p]
    j = pj[p]
    o = image[p]
    return i, j, x[j, 0] - x[i, 0] + offsets[o, 0], x[j, 1] - x[i, 1] + offsets[o, 1]


@numba.njit(cache=True, inline="always")
def to_cartesian(sx, sy, B):
    """``(sx, sy) @ B``: the one place fractional coordinates become Cartesian.

    ``B`` is a 2x2 array or a nested tuple ``((B00, B01), (B10, B11))``.
    """
    return sx * B[0][0] + sy * B[1][0], sx * B[0][1] + sy * B[1][1]


@_jit
def cartesian(s, B, out):
    """``out = s @ B`` row by row (with :func:`to_cartesian`); returns ``out``."""
    for q in range(s.shape[0]):
        out[q, 0], out[q, 1] = to_cartesian(s[q, 0], s[q, 1], B)
    return out


@numba.njit(cache=True, inline="always")
def _place(positions, rank, B_inv, B, s_ref, keep, x_ref, w, m, h2, x_out, seen, s_out):
    """Put the discs, in Cartesian coordinates, at the images nearest their build-time ones.

    Per user disc ``i`` (internal number ``k = rank[i]``), user order:
    ``x_ref[i]`` is where the disc was at the build, carried affinely into the
    current cell ``B``, and ``w[i] = m[i] @ B`` the lattice vector from the
    user's periodic image of the disc to the list's (``m`` integers).  If
    ``s_ref`` (the fractional coordinates at the build) is not empty, both
    are computed in this pass instead, ``x_ref[i] = s_ref[i] @ B`` (a new
    cell), and stored only if ``keep``.  The displacement since the build is
    ``u = p_i - w_i - x_ref[i]``.  While ``|u|**2 < h2`` (``h2 < (h/2)**2``,
    ``h`` the smallest spacing of lattice lines, so that no other image is
    nearer) the disc is at ``x_out[k] = p_i - w_i``: no lattice arithmetic.  Otherwise (the
    user wrapped the disc, or it moved far) its image is found,
    ``n = rint(u @ B_inv)``, and kept: ``m_i += n``, ``w_i += n @ B``.  So
    wrapping, unwrapped coordinates and box flips never count as motion.

    ``seen`` (N x 3, user order) receives a copy of ``positions`` in the same
    pass.  If ``s_out`` is not empty (0 x 2 means "do not store") it receives
    ``u @ B_inv - n`` (internal order): the list build calls this with
    ``x_ref = w = m = 0`` and ``h2 = 0``, which wraps every disc into
    ``[-1/2, 1/2]`` of the cell and fills ``m``, ``w``.  Reads in the user's
    order and scatters the writes, which is about twice as fast as gathering
    the reads when the user's order is random in space.  Returns the largest
    ``|u|**2``, or -1.0 if a position (z included) is not finite or too large
    to have a fractional coordinate (``m``, ``w`` are then unreliable).
    """
    umax2 = 0.0
    finite = True
    keep_s = s_out.shape[0] > 0   # constants where inlined: the branches fold away
    new_cell = s_ref.shape[0] > 0
    # the matrices as locals: the compiler cannot tell they are not aliased
    # by the outputs and would reload them for every disc
    inv = ((B_inv[0, 0], B_inv[0, 1]), (B_inv[1, 0], B_inv[1, 1]))
    cell = ((B[0, 0], B[0, 1]), (B[1, 0], B[1, 1]))
    for i in range(rank.shape[0]):
        px = positions[i, 0]
        py = positions[i, 1]
        pz = positions[i, 2]
        seen[i, 0] = px
        seen[i, 1] = py
        seen[i, 2] = pz
        if new_cell:
            rx, ry = to_cartesian(s_ref[i, 0], s_ref[i, 1], cell)
            wx, wy = to_cartesian(m[i, 0], m[i, 1], cell)
            if keep:
                x_ref[i, 0], x_ref[i, 1] = rx, ry
                w[i, 0], w[i, 1] = wx, wy
        else:
            rx, ry = x_ref[i, 0], x_ref[i, 1]
            wx, wy = w[i, 0], w[i, 1]
        xx = px - wx
        xy = py - wy
        ux = xx - rx
        uy = xy - ry
        r2 = ux * ux + uy * uy
        k = rank[i]
        # 0 * pz is NaN for a non-finite z: such a disc takes the checked path
        if not r2 + 0.0 * pz < h2:
            tx, ty = to_cartesian(ux, uy, inv)
            nx = np.rint(tx)
            ny = np.rint(ty)
            vx, vy = to_cartesian(nx, ny, cell)
            xx -= vx
            xy -= vy
            ux -= vx
            uy -= vy
            r2 = ux * ux + uy * uy
            # NaN or inf in, or too large for the cell, all end as a non-finite r2
            finite &= np.isfinite(r2 + pz)
            m[i, 0] += nx
            m[i, 1] += ny
            if keep or not new_cell:
                w[i, 0] = wx + vx
                w[i, 1] = wy + vy
            if keep_s:
                s_out[k, 0] = tx - nx
                s_out[k, 1] = ty - ny
        x_out[k, 0] = xx
        x_out[k, 1] = xy
        umax2 = max(umax2, r2)
    return umax2 if finite else -1.0


@_jit
def place_discs(positions, rank, B_inv, B, x_ref, w, m, h2, x_out, seen):
    """:func:`_place` in the cell of ``x_ref`` and ``w``: a move of the discs, the common call."""
    return _place(positions, rank, B_inv, B, x_out[:0], False, x_ref, w, m, h2, x_out, seen,
                  x_out[:0])


@_jit
def place_discs_new_cell(positions, rank, B_inv, B, s_ref, keep, x_ref, w, m, h2, x_out, seen):
    """:func:`_place` in a new cell ``B``: ``x_ref = s_ref @ B`` and ``w = m @ B`` are
    computed in the same pass (``s_ref``: fractional coordinates at the build,
    user order) and stored if ``keep``.  Storing them costs about 5 % at large
    N, wasted when the cell changes at every call (a shear)."""
    return _place(positions, rank, B_inv, B, s_ref, keep, x_ref, w, m, h2, x_out, seen,
                  x_out[:0])


@_jit
def wrap_into_cell(positions, B_inv, B, s_out, x_out, m, w, seen):
    """The build's placement: every disc into ``[-1/2, 1/2]`` of cell ``B``, user order.

    ``s_out`` the fractional and ``x_out`` the Cartesian coordinates there,
    ``m`` and ``w = m @ B`` the lattice shift taking the user's image of each
    disc there (arrays of zeros on input).  Returns as :func:`_place`.
    """
    n = positions.shape[0]
    rank = np.arange(n, dtype=np.uint32)
    return _place(positions, rank, B_inv, B, x_out[:0], False, np.zeros((n, 2)), w, m, 0.0,
                  x_out, seen, s_out)


@numba.njit(cache=True, inline="always")
def inner_count(image, offsets):
    """How many leading entries pair discs directly, without an image vector.

    The list keeps the entries of the zero lattice shift first, and that
    shift is always ``lattice_shifts[0]`` (:class:`~ase_granular.neighbours.NeighbourList`):
    for them ``D = x_j - x_i`` exactly, with no image vector to load or add.
    A binary search for the first entry with another image.
    """
    if offsets.shape[0] == 0 or offsets[0, 0] != 0.0 or offsets[0, 1] != 0.0:
        return 0
    lo = 0
    hi = image.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if image[mid] == 0:
            lo = mid + 1
        else:
            hi = mid
    return lo


@numba.njit(cache=True, inline="always")
def _entry(p, pi, pj, image, offsets, x, shifted):
    """:func:`pair_vector` of entry ``p``; ``shifted=False`` for an entry of the zero shift."""
    if shifted:
        return pair_vector(p, pi, pj, image, offsets, x)
    i = pi[p]
    j = pj[p]
    return i, j, x[j, 0] - x[i, 0], x[j, 1] - x[i, 1]


@numba.njit(cache=True, inline="always")
def _force_loop(lo, hi, shifted, pi, pj, image, offsets, x, radii, k, alpha, f):
    """Entries ``lo..hi``: add their forces to ``f``; return ``(alpha * energy, Oxx, Oyy, Oxy)``.

    ``O = sum (S B) (x) f`` is the part of the virial from the image vectors
    (0 for the zero shift; dead code where unused).
    """
    e = 0.0
    oxx = 0.0
    oyy = 0.0
    oxy = 0.0
    for p in range(lo, hi):
        i, j, dx, dy = _entry(p, pi, pj, image, offsets, x, shifted)
        ea, c = _pair_terms(dx, dy, radii[i] + radii[j], k, alpha)
        e += ea
        fx = c * dx
        fy = c * dy
        _add_pair_force(f, i, j, fx, fy)
        if shifted:
            o = image[p]
            oxx += offsets[o, 0] * fx
            oyy += offsets[o, 1] * fy
            oxy += offsets[o, 0] * fy
    return e, oxx, oyy, oxy


@numba.njit(cache=True, inline="always")
def _energy_loop(lo, hi, shifted, pi, pj, image, offsets, x, radii, k, alpha):
    """``alpha`` times the energy of entries ``lo..hi``."""
    e = 0.0
    for p in range(lo, hi):
        i, j, dx, dy = _entry(p, pi, pj, image, offsets, x, shifted)
        e += _pair_terms(dx, dy, radii[i] + radii[j], k, alpha)[0]
    return e


@_jit
def energy(pi, pj, image, offsets, x, radii, k, alpha):
    """Total energy only."""
    inner = inner_count(image, offsets)
    e = _energy_loop(0, inner, False, pi, pj, image, offsets, x, radii, k, alpha)
    e += _energy_loop(inner, pi.shape[0], True, pi, pj, image, offsets, x, radii, k, alpha)
    return e / alpha


@_jit
def accumulate_forces(pi, pj, image, offsets, x, radii, k, alpha, f):
    """Add the pair forces to ``f`` (internal order, N x 2); return the energy.

    The core of :func:`energy_forces`.
    """
    inner = inner_count(image, offsets)
    e = _force_loop(0, inner, False, pi, pj, image, offsets, x, radii, k, alpha, f)[0]
    e += _force_loop(inner, pi.shape[0], True, pi, pj, image, offsets, x, radii, k, alpha, f)[0]
    return e / alpha


@_jit
def add_forces(pi, pj, image, offsets, x, radii, k, alpha, f):
    """Add the pair forces to ``f`` (internal order, N x 2), nothing else.

    The minimisers' kernel: FIRE needs no energy, and not summing it saves
    about 5 % of :func:`accumulate_forces` (the forces are the same bits).
    """
    inner = inner_count(image, offsets)
    _force_loop(0, inner, False, pi, pj, image, offsets, x, radii, k, alpha, f)
    _force_loop(inner, pi.shape[0], True, pi, pj, image, offsets, x, radii, k, alpha, f)


@_jit
def energy_forces(pi, pj, image, offsets, x, radii, k, alpha, rank):
    """Total energy and forces (N x 3 in the user's order, z = 0)."""
    f = np.zeros((rank.shape[0], 2))
    e = accumulate_forces(pi, pj, image, offsets, x, radii, k, alpha, f)
    return e, _to_user_order(f, rank)


@_jit
def accumulate_forces_virial(pi, pj, image, offsets, x, radii, k, alpha, f, w):
    """As :func:`accumulate_forces`, with ``f`` zero on entry, also adding the virial
    ``W = sum D (x) f`` to ``w = [wxx, wyy, wxy]``; returns the energy.

    With ``D = x_j - x_i + S B``, ``W = sum_k x_k (x) f_k + sum (S B) (x) f``:
    a pass over the discs and, per pair, only the few entries with an image
    vector (at N = 1024 about 3 %), instead of six operations for every pair.
    The rounding of the first sum is about ``eps |x| |f_k|`` a disc, below
    the precision floor ``eps |x| / delta`` of the pair forces themselves.
    """
    inner = inner_count(image, offsets)
    e = _force_loop(0, inner, False, pi, pj, image, offsets, x, radii, k, alpha, f)[0]
    es, oxx, oyy, oxy = _force_loop(inner, pi.shape[0], True, pi, pj, image, offsets, x, radii,
                                    k, alpha, f)
    wxx = 0.0
    wyy = 0.0
    wxy = 0.0
    for q in range(f.shape[0]):
        wxx += x[q, 0] * f[q, 0]
        wyy += x[q, 1] * f[q, 1]
        wxy += x[q, 0] * f[q, 1]
    w[0] += wxx + oxx
    w[1] += wyy + oyy
    w[2] += wxy + oxy
    return (e + es) / alpha


@_jit
def energy_forces_stress(pi, pj, image, offsets, x, radii, k, alpha, rank, volume):
    """Total energy, forces (N x 3, user order) and the ASE Voigt stress ``-W / volume``.

    ``W = sum D (x) f`` is the virial; the stress has ``xx, yy, xy`` and zeros
    for ``zz, yz, xz``.
    """
    f = np.zeros((rank.shape[0], 2))
    w = np.zeros(3)
    e = accumulate_forces_virial(pi, pj, image, offsets, x, radii, k, alpha, f, w)
    stress = np.zeros(6)
    stress[0] = -w[0] / volume
    stress[1] = -w[1] / volume
    stress[5] = -w[2] / volume
    return e, _to_user_order(f, rank), stress


@_jit
def per_disc(pi, pj, image, offsets, x, radii, k, alpha, rank):
    """Everything, per disc, in the user's order.

    Returns ``(energies (N), forces (N x 3), virials (N x 2 x 2))``.  Each pair
    gives half its energy and half its virial to each of its discs, so the
    per-disc values sum to the totals.
    """
    n = rank.shape[0]
    f = np.zeros((n, 2))
    en = np.zeros(n)
    w = np.zeros((n, 3))  # xx, yy, xy
    for p in range(pi.shape[0]):
        i, j, dx, dy = pair_vector(p, pi, pj, image, offsets, x)
        ea, c = _pair_terms(dx, dy, radii[i] + radii[j], k, alpha)
        half_e = 0.5 * ea / alpha
        en[i] += half_e
        en[j] += half_e
        fx = c * dx
        fy = c * dy
        _add_pair_force(f, i, j, fx, fy)
        for q in (i, j):
            w[q, 0] += 0.5 * dx * fx
            w[q, 1] += 0.5 * dy * fy
            w[q, 2] += 0.5 * dx * fy
    energies = np.empty(n)
    virials = np.empty((n, 2, 2))
    for u in range(n):
        q = rank[u]
        energies[u] = en[q]
        virials[u, 0, 0] = w[q, 0]
        virials[u, 1, 1] = w[q, 1]
        virials[u, 0, 1] = w[q, 2]
        virials[u, 1, 0] = w[q, 2]
    return energies, _to_user_order(f, rank), virials


@_jit
def overlapping(pi, pj, image, offsets, x, radii):
    """Boolean mask over the list: which entries overlap (|D| < r_i + r_j)."""
    out = np.zeros(pi.shape[0], dtype=np.bool_)
    for p in range(pi.shape[0]):
        i, j, dx, dy = pair_vector(p, pi, pj, image, offsets, x)
        sigma = radii[i] + radii[j]
        out[p] = dx * dx + dy * dy < sigma * sigma
    return out


@numba.njit(cache=True, inline="always")
def _to_user_order(f, rank):
    """Forces in internal order (N x 2) -> N x 3 in the user's order, z = 0.

    Gathers (sequential writes, ``rank[u]`` the internal number of user disc
    ``u``): at large N a third faster than scattering by ``order``.
    """
    out = np.empty((rank.shape[0], 3))
    for u in range(rank.shape[0]):
        q = rank[u]
        out[u, 0] = f[q, 0]
        out[u, 1] = f[q, 1]
        out[u, 2] = 0.0
    return out


@numba.njit(cache=True, inline="always")
def _differ(a, b):
    """Whether flat arrays ``a`` and ``b`` differ anywhere (NaN differs from itself).

    Counts mismatches over fixed blocks of 256 without branching, which
    vectorises, and stops after the first block with one: an unchanged array
    is read at full speed, a changed one (a move of the discs) usually after
    its first block.
    """
    n = a.shape[0]
    whole = n - n % 256
    for start in range(0, whole, 256):
        count = 0
        for q in range(256):
            count += a[start + q] != b[start + q]
        if count:
            return True
    count = 0
    for q in range(whole, n):
        count += a[q] != b[q]
    return count != 0


@_jit
def changes(positions, old_positions, cell, old_cell, pbc, old_pbc, radius, old_radius):
    """Exact comparison of a configuration with the last one, in one pass.

    Returns a bit mask: 1 positions, 2 cell, 4 pbc, 8 radius changed.  NaN
    compares unequal, so a NaN input is always seen as a change.  Shapes must
    match.
    """
    changed = 0
    if _differ(positions.ravel(), old_positions.ravel()):
        changed |= 1
    if _differ(cell.ravel(), old_cell.ravel()):
        changed |= 2
    for n in range(3):
        if pbc[n] != old_pbc[n]:
            changed |= 4
    if _differ(radius, old_radius):
        changed |= 8
    return changed

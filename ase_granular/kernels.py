"""Compiled pair kernels (numba) on a :class:`~ase_granular.neighbours.PairView`.

Layer: core.  Every kernel walks the half list of the view and forms the pair
vector from Cartesian positions in the current cell::

    D = x_nc[j] - x_nc[i] + offset_sc[image]      (from disc i to an image of disc j)

which is exact for any cell, however strained: no minimum-image step.  For a
pair in contact (:mod:`ase_granular.contact`: ``delta = r_i + r_j - |D| > 0``)::

    energy  phi = k delta**alpha / alpha
    force   f   = k delta**(alpha - 1) D / |D|      (on j; -f on i)
    virial  W   = sum D (x) f,    ASE stress = -W / V

Per-disc results are written in the user's order (``rank_u``).  Coincident
discs (``|D| = 0``) keep their finite energy but get zero force and virial;
nothing here produces NaN from finite input.  Plain IEEE arithmetic (no
fastmath), every kernel forming a pair's terms with the same operations, so
the energy alone and the energy with forces agree to the last bit.  The
``*_spread`` entry points take the view's fields spread out, for the
calculator's hot path.  Derivation: ``docs/theory.md``, sections "The pair
vector from a cached list" and "Virial and stress sign"; the performance
choices: ``docs/performance.md``, "How the per-call cost was brought down".
"""
import numpy as np

from .contact import energy_times_alpha, force_magnitude, in_contact
from .jit import inline, jit
from .neighbours import PairView

_UP, _DOWN = 2.0 ** 600, 2.0 ** -600     # exact scalings for tiny pair vectors


@inline
def pair_distance(dx, dy, r2):
    """``|D|`` from ``r2 = dx^2 + dy^2``, accurate even where r2 is subnormal or underflows.

    Below ``|D| ~ 1e-100``, r2 has lost digits; there the components are scaled
    by 2**600 (exactly) first.  The branch is never taken in practice.
    """
    if r2 < 1e-200:
        ux = dx * _UP
        uy = dy * _UP
        return np.sqrt(ux * ux + uy * uy) * _DOWN
    return np.sqrt(r2)


@inline
def pair_geometry(dx, dy, sigma):
    """``(d, delta)``: the distance and the overlap ``sigma - d`` of a pair vector.

    The one place a distance becomes an overlap; the contact test is
    :func:`ase_granular.contact.in_contact` of ``delta``.
    """
    d = pair_distance(dx, dy, dx * dx + dy * dy)
    return d, sigma - d


@inline
def entry_geometry(overlap_p, given, p, dx, dy, sigma):
    """``(d, delta)`` of list entry ``p`` with pair vector ``(dx, dy)``: :func:`pair_geometry`,
    the overlap taken from ``overlap_p`` (the view's) if ``given`` (:func:`carries_overlaps`).

    The one place a kernel reads an entry's overlap: the view carries overlaps
    when the positions have low parts (:mod:`ase_granular.extended`), formed
    there to a few ulps of themselves.  The caller reads ``pairs.overlap_p``
    and ``given`` once, before its loop, and the energy and force kernels
    pass ``given`` as a constant, one copy of the loop for each (an array read
    from the view inside the loop cost numba a reference count per entry, and
    a test of ``given`` per entry kept the loop from vectorising: 17 and 2.5
    times the plain energy kernel, measured).
    """
    d, delta = pair_geometry(dx, dy, sigma)
    if given:
        delta = overlap_p[p]
    return d, delta


@inline
def carries_overlaps(pairs):
    """Whether the view carries its own overlaps and pair vectors (positions in
    double-double)."""
    return pairs.overlap_p.shape[0] != 0


@inline
def entry_vector(pairs, vector_pc, given, p):
    """:func:`pair_vector` of entry ``p``, or ``vector_pc[p]`` (the view's, read by the caller
    before its loop) if ``given`` (:func:`carries_overlaps`)."""
    if given:
        return pairs.i_p[p], pairs.j_p[p], vector_pc[p, 0], vector_pc[p, 1]
    return pair_vector(pairs, p)


@inline
def _pair_terms(overlap_p, given, p, dx, dy, sigma, k, alpha):
    """``(alpha * phi, c)`` of entry ``p``: its energy times alpha and ``|f| / |D|``.

    Both are 0 out of contact, and ``c`` is 0 for coincident discs.
    """
    d, delta = entry_geometry(overlap_p, given, p, dx, dy, sigma)
    delta = max(delta, 0.0)
    fmag = force_magnitude(delta, k, alpha)
    return energy_times_alpha(delta, fmag), (fmag / d if d > 0.0 else 0.0)


@inline
def _add_pair_force(f, i, j, fx, fy):
    """Force (fx, fy) on disc j, its reaction on disc i."""
    f[j, 0] += fx
    f[j, 1] += fy
    f[i, 0] -= fx
    f[i, 1] -= fy


@inline
def pair_vector(pairs, p):
    """``(i, j, Dx, Dy)`` of list entry ``p``, from the positions (:func:`entry_vector`: the
    view's own vectors where it carries them)."""
    i = pairs.i_p[p]
    j = pairs.j_p[p]
    o = pairs.image_p[p]
    x = pairs.x_nc
    return (i, j, x[j, 0] - x[i, 0] + pairs.offset_sc[o, 0],
            x[j, 1] - x[i, 1] + pairs.offset_sc[o, 1])


@inline
def inner_count(image_p, offset_sc):
    """How many leading entries pair discs directly, without an image vector.

    The list keeps the entries of the zero lattice shift first, and that
    shift is always the first (:class:`~ase_granular.neighbours.PairView`):
    for them ``D = x_j - x_i`` exactly.  A binary search for the first entry
    with another image.
    """
    if offset_sc.shape[0] == 0 or offset_sc[0, 0] != 0.0 or offset_sc[0, 1] != 0.0:
        return 0
    lo = 0
    hi = image_p.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if image_p[mid] == 0:
            lo = mid + 1
        else:
            hi = mid
    return lo


@inline
def _entry(pairs, vector_pc, given, p, shifted):
    """:func:`entry_vector` of entry ``p``; ``shifted=False`` for an entry of the zero shift."""
    if shifted or given:
        return entry_vector(pairs, vector_pc, given, p)
    i = pairs.i_p[p]
    j = pairs.j_p[p]
    x = pairs.x_nc
    return i, j, x[j, 0] - x[i, 0], x[j, 1] - x[i, 1]


@inline
def _force_loop(pairs, lo, hi, shifted, given, f):
    """Entries ``lo..hi``: add their forces to ``f``; return ``(alpha * energy, Oxx, Oyy, Oxy)``.

    ``O = sum (S B) (x) f`` is the part of the virial from the image vectors
    (0 for the zero shift; dead code where unused); for a view with its own
    pair vectors (``given``, a constant), ``O = sum D (x) f``, the whole virial
    (below).
    """
    overlap_p, vector_pc = pairs.overlap_p, pairs.vector_pc
    e = 0.0
    oxx = 0.0
    oyy = 0.0
    oxy = 0.0
    radius_n, k, alpha, offset_sc = pairs.radius_n, pairs.k, pairs.alpha, pairs.offset_sc
    for p in range(lo, hi):
        i, j, dx, dy = _entry(pairs, vector_pc, given, p, shifted)
        ea, c = _pair_terms(overlap_p, given, p, dx, dy, radius_n[i] + radius_n[j], k, alpha)
        e += ea
        fx = c * dx
        fy = c * dy
        _add_pair_force(f, i, j, fx, fy)
        if given:
            oxx += dx * fx
            oyy += dy * fy
            oxy += dx * fy
        elif shifted:
            o = pairs.image_p[p]
            oxx += offset_sc[o, 0] * fx
            oyy += offset_sc[o, 1] * fy
            oxy += offset_sc[o, 0] * fy
    return e, oxx, oyy, oxy


@inline
def _energy_loop(pairs, lo, hi, shifted, given):
    """``alpha`` times the energy of entries ``lo..hi``."""
    e = 0.0
    radius_n, k, alpha = pairs.radius_n, pairs.k, pairs.alpha
    overlap_p, vector_pc = pairs.overlap_p, pairs.vector_pc
    for p in range(lo, hi):
        i, j, dx, dy = _entry(pairs, vector_pc, given, p, shifted)
        e += _pair_terms(overlap_p, given, p, dx, dy, radius_n[i] + radius_n[j], k, alpha)[0]
    return e


@inline
def _energy_entries(pairs, given):
    """``alpha`` times the energy of every entry (``given`` a constant: two loops each)."""
    inner = inner_count(pairs.image_p, pairs.offset_sc)
    return (_energy_loop(pairs, 0, inner, False, given)
            + _energy_loop(pairs, inner, pairs.i_p.shape[0], True, given))


@inline
def _force_entries(pairs, f, given):
    """:func:`_force_loop` over every entry: ``(alpha * energy, Oxx, Oyy, Oxy)`` of both
    runs of entries summed (``given`` a constant)."""
    inner = inner_count(pairs.image_p, pairs.offset_sc)
    e, ixx, iyy, ixy = _force_loop(pairs, 0, inner, False, given, f)
    es, oxx, oyy, oxy = _force_loop(pairs, inner, pairs.i_p.shape[0], True, given, f)
    return e + es, ixx + oxx, iyy + oyy, ixy + oxy


@inline
def _forces(pairs, f):
    """:func:`_force_entries` with the copy of the loops for the view (:func:`carries_overlaps`)."""
    if carries_overlaps(pairs):
        return _force_entries(pairs, f, True)
    return _force_entries(pairs, f, False)


@jit
def energy(pairs):
    """Total energy only."""
    if carries_overlaps(pairs):
        return _energy_entries(pairs, True) / pairs.alpha
    return _energy_entries(pairs, False) / pairs.alpha


@jit
def accumulate_forces(pairs, f_nc):
    """Add the pair forces to ``f_nc`` (internal order, N x 2); return the energy."""
    return _forces(pairs, f_nc)[0] / pairs.alpha


@jit
def add_forces(pairs, f_nc):
    """Add the pair forces to ``f_nc`` (internal order, N x 2), nothing else.

    The minimisers' kernel: FIRE needs no energy (the forces are the same bits
    as :func:`accumulate_forces`').
    """
    _forces(pairs, f_nc)


@jit
def energy_forces(pairs):
    """Total energy and forces (N x 3 in the user's order, z = 0)."""
    f_nc = np.zeros((pairs.rank_u.shape[0], 2))
    e = accumulate_forces(pairs, f_nc)
    return e, to_user_order(f_nc, pairs.rank_u)


@jit
def accumulate_forces_virial(pairs, f_nc, w):
    """As :func:`accumulate_forces`, with ``f_nc`` zero on entry, also adding the virial
    ``W = sum D (x) f`` to ``w = [wxx, wyy, wxy]``; returns the energy.

    With ``D = x_j - x_i + S B``, ``W = sum_n x_n (x) f_n + sum (S B) (x) f``.  A
    view with its own pair vectors (double-double positions) sums ``D (x) f`` per
    pair instead: its ``D`` is not ``x_j - x_i + S B`` in double, and the per-disc
    form would cancel terms of size ``L |f|`` back to the ``eps L`` those vectors
    remove.
    """
    e, oxx, oyy, oxy = _forces(pairs, f_nc)
    wxx = 0.0
    wyy = 0.0
    wxy = 0.0
    x = pairs.x_nc
    for q in range(0 if carries_overlaps(pairs) else f_nc.shape[0]):
        wxx += x[q, 0] * f_nc[q, 0]
        wyy += x[q, 1] * f_nc[q, 1]
        wxy += x[q, 0] * f_nc[q, 1]
    w[0] += wxx + oxx
    w[1] += wyy + oyy
    w[2] += wxy + oxy
    return e / pairs.alpha


@jit
def energy_forces_stress(pairs, volume):
    """Total energy, forces (N x 3, user order) and the ASE Voigt stress ``-W / volume``.

    ``W = sum D (x) f`` is the virial; the stress has ``xx, yy, xy`` and zeros
    for ``zz, yz, xz``.
    """
    f_nc = np.zeros((pairs.rank_u.shape[0], 2))
    w = np.zeros(3)
    e = accumulate_forces_virial(pairs, f_nc, w)
    stress = np.zeros(6)
    stress[0] = -w[0] / volume
    stress[1] = -w[1] / volume
    stress[5] = -w[2] / volume
    return e, to_user_order(f_nc, pairs.rank_u), stress


@jit
def per_disc(pairs):
    """Everything, per disc, in the user's order.

    Returns ``(energies (N), forces (N x 3), virials (N x 2 x 2))``.  Each pair
    gives half its energy and half its virial to each of its discs, so the
    per-disc values sum to the totals.
    """
    rank_u = pairs.rank_u
    n = rank_u.shape[0]
    f_nc = np.zeros((n, 2))
    e_n = np.zeros(n)
    w_n = np.zeros((n, 3))  # xx, yy, xy
    radius_n, k, alpha = pairs.radius_n, pairs.k, pairs.alpha
    overlap_p, vector_pc, given = pairs.overlap_p, pairs.vector_pc, carries_overlaps(pairs)
    for p in range(pairs.i_p.shape[0]):
        i, j, dx, dy = entry_vector(pairs, vector_pc, given, p)
        ea, c = _pair_terms(overlap_p, given, p, dx, dy, radius_n[i] + radius_n[j], k, alpha)
        half_e = 0.5 * ea / alpha
        e_n[i] += half_e
        e_n[j] += half_e
        fx = c * dx
        fy = c * dy
        _add_pair_force(f_nc, i, j, fx, fy)
        for q in (i, j):
            w_n[q, 0] += 0.5 * dx * fx
            w_n[q, 1] += 0.5 * dy * fy
            w_n[q, 2] += 0.5 * dx * fy
    energies = np.empty(n)
    virials = np.empty((n, 2, 2))
    for u in range(n):
        q = rank_u[u]
        energies[u] = e_n[q]
        virials[u, 0, 0] = w_n[q, 0]
        virials[u, 1, 1] = w_n[q, 1]
        virials[u, 0, 1] = w_n[q, 2]
        virials[u, 1, 0] = w_n[q, 2]
    return energies, to_user_order(f_nc, rank_u), virials


@jit
def contact_mask(pairs):
    """Boolean mask over the list: which entries are in contact.

    :func:`ase_granular.contact.in_contact` of the overlap from the same
    distance as the energy kernels, so a pair counts as a contact exactly
    when it has energy.
    """
    out = np.zeros(pairs.i_p.shape[0], dtype=np.bool_)
    overlap_p, vector_pc, given = pairs.overlap_p, pairs.vector_pc, carries_overlaps(pairs)
    for p in range(pairs.i_p.shape[0]):
        i, j, dx, dy = entry_vector(pairs, vector_pc, given, p)
        out[p] = in_contact(entry_geometry(overlap_p, given, p, dx, dy,
                                           pairs.radius_n[i] + pairs.radius_n[j])[1])
    return out


@inline
def to_user_order(f_nc, rank_u):
    """Forces in internal order (N x 2) -> N x 3 in the user's order, z = 0.

    Gathers (sequential writes), which at large N beats scattering.
    """
    out = np.empty((rank_u.shape[0], 3))
    for u in range(rank_u.shape[0]):
        q = rank_u[u]
        out[u, 0] = f_nc[q, 0]
        out[u, 1] = f_nc[q, 1]
        out[u, 2] = 0.0
    return out


@jit
def forces_to_user_order(f_nc, rank_u):
    """:func:`to_user_order`, callable from Python."""
    return to_user_order(f_nc, rank_u)


# ------------------------------------------------------------------ Python entry points
@jit
def energy_spread(*fields):
    """:func:`energy` of ``PairView(*fields)``."""
    return energy(PairView(*fields))


@jit
def energy_forces_spread(*fields):
    """:func:`energy_forces` of ``PairView(*fields)``."""
    return energy_forces(PairView(*fields))


@jit
def energy_forces_stress_spread(volume, *fields):
    """:func:`energy_forces_stress` of ``PairView(*fields)``."""
    return energy_forces_stress(PairView(*fields), volume)


@jit
def per_disc_spread(*fields):
    """:func:`per_disc` of ``PairView(*fields)``."""
    return per_disc(PairView(*fields))

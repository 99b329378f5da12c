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
from numba import prange

from .contact import energy_times_alpha, force_magnitude, in_contact
from .jit import inline, jit, pjit
from .neighbours import PairView
from .threads import add_spills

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
def _force_loop(pairs, lo, hi, shifted, given, f, spilling, own_hi, spill):
    """Entries ``lo..hi``: add their forces to ``f``; return ``(alpha * energy, Oxx, Oyy, Oxy)``.

    ``O = sum (S B) (x) f`` is the part of the virial from the image vectors
    (0 for the zero shift; dead code where unused); for a view with its own
    pair vectors (``given``, a constant), ``O = sum D (x) f``, the whole virial
    (below).  ``spilling`` (a constant) is a chunk of the threaded kernels
    (:func:`_forces_chunked`): a force on a disc ``j >= own_hi``, which another
    chunk owns, goes to row ``j - own_hi`` of ``spill`` instead of ``f``.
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
        if spilling and j >= own_hi:
            spill[j - own_hi, 0] += fx
            spill[j - own_hi, 1] += fy
            f[i, 0] -= fx
            f[i, 1] -= fy
        else:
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
    e, ixx, iyy, ixy = _force_loop(pairs, 0, inner, False, given, f, False, 0, f)
    es, oxx, oyy, oxy = _force_loop(pairs, inner, pairs.i_p.shape[0], True, given, f, False, 0,
                                    f)
    return e + es, ixx + oxx, iyy + oyy, ixy + oxy


@inline
def _forces(pairs, f):
    """:func:`_force_entries` with the copy of the loops for the view (:func:`carries_overlaps`)."""
    if carries_overlaps(pairs):
        return _force_entries(pairs, f, True)
    return _force_entries(pairs, f, False)


# ------------------------------------------------------------------ threaded kernels
@inline
def _forces_chunked(pairs, f, plan, given, zero):
    """:func:`_force_entries` in the chunks of ``plan`` (a :class:`~ase_granular.threads.ChunkPlan`
    of the view's list), one thread each.

    Each chunk adds its entries' forces on its own discs to ``f`` and the
    rest to its spill rows, which are then added in chunk order, then the
    image entries serially; the energy and ``O`` of the chunks are summed in
    chunk order.  Deterministic: the bits depend on the plan only.  With
    ``zero`` (a constant) each chunk first zeroes its own rows of ``f`` (no
    chunk writes another's rows directly), in the same parallel region.
    """
    e_lo, d_lo, s_off = plan
    chunks = e_lo.shape[0] - 1
    spill = np.zeros((s_off[chunks], 2))
    part = np.zeros((chunks, 4))
    for t in prange(chunks):
        if zero:
            for q in range(d_lo[t], d_lo[t + 1]):
                f[q, 0] = 0.0
                f[q, 1] = 0.0
        e, oxx, oyy, oxy = _force_loop(pairs, e_lo[t], e_lo[t + 1], False, given, f, True,
                                       d_lo[t + 1], spill[s_off[t]:s_off[t + 1]])
        part[t, 0] = e
        part[t, 1] = oxx
        part[t, 2] = oyy
        part[t, 3] = oxy
    add_spills(f, spill, d_lo, s_off)
    e, oxx, oyy, oxy = _force_loop(pairs, e_lo[chunks], pairs.i_p.shape[0], True, given, f,
                                   False, 0, f)
    total = np.zeros(4)
    for t in range(chunks):
        for c in range(4):
            total[c] += part[t, c]
    return total[0] + e, total[1] + oxx, total[2] + oyy, total[3] + oxy


@inline
def forces_chunked(pairs, f, plan, zero):
    """:func:`_forces_chunked` with the copy of the loops for the view (:func:`carries_overlaps`):
    adds the forces to ``f`` (zeroed first if ``zero``, a constant).  Returns
    ``(alpha * energy, O)``."""
    if carries_overlaps(pairs):
        return _forces_chunked(pairs, f, plan, True, zero)
    return _forces_chunked(pairs, f, plan, False, zero)


@inline
def disc_virial(x, f, lo, hi):
    """``sum_n x_n (x) f_n`` over discs ``lo..hi``: ``(xx, yy, xy)``."""
    wxx = 0.0
    wyy = 0.0
    wxy = 0.0
    for q in range(lo, hi):
        wxx += x[q, 0] * f[q, 0]
        wyy += x[q, 1] * f[q, 1]
        wxy += x[q, 0] * f[q, 1]
    return wxx, wyy, wxy


@inline
def _to_user_chunked(pairs, f_nc, d_lo, virial):
    """The forces in the user's order (N x 3, z = 0), each chunk scattering its own discs'
    rows, and with ``virial`` (a constant) ``sum_n x_n (x) f_n`` from the same pass, summed in
    chunk order (a view with its own pair vectors has it in ``O``: 0 here).

    A scatter, not :func:`to_user_order`'s gather: each thread reads its own
    rows of ``f_nc``, still in its cache (measured: 0.47 against 0.59 ms for
    gather and virial at N = 262144 on two threads).
    """
    chunks = d_lo.shape[0] - 1
    order = pairs.order_n
    x = pairs.x_nc
    out = np.empty((order.shape[0], 3))
    part = np.zeros((chunks, 3))
    per_disc = virial and not carries_overlaps(pairs)
    for t in prange(chunks):
        wxx = 0.0
        wyy = 0.0
        wxy = 0.0
        for q in range(d_lo[t], d_lo[t + 1]):
            fx = f_nc[q, 0]
            fy = f_nc[q, 1]
            if per_disc:
                wxx += x[q, 0] * fx
                wyy += x[q, 1] * fy
                wxy += x[q, 0] * fy
            u = order[q]
            out[u, 0] = fx
            out[u, 1] = fy
            out[u, 2] = 0.0
        part[t, 0] = wxx
        part[t, 1] = wyy
        part[t, 2] = wxy
    w = np.zeros(3)
    for t in range(chunks):
        for c in range(3):
            w[c] += part[t, c]
    return out, w


@pjit
def energy_forces_stress_threaded(e_lo, d_lo, s_off, volume, *fields):
    """:func:`energy_forces_stress` of ``PairView(*fields)`` in the chunks of a
    :class:`~ase_granular.threads.ChunkPlan` of its list."""
    pairs = PairView(*fields)
    f_nc = np.empty((pairs.rank_u.shape[0], 2))
    e, oxx, oyy, oxy = forces_chunked(pairs, f_nc, (e_lo, d_lo, s_off), True)
    forces, w = _to_user_chunked(pairs, f_nc, d_lo, True)
    stress = np.zeros(6)
    stress[0] = -(w[0] + oxx) / volume
    stress[1] = -(w[1] + oyy) / volume
    stress[5] = -(w[2] + oxy) / volume
    return e / pairs.alpha, forces, stress


@pjit
def energy_forces_threaded(e_lo, d_lo, s_off, *fields):
    """:func:`energy_forces` of ``PairView(*fields)`` in the chunks of a plan of its list."""
    pairs = PairView(*fields)
    f_nc = np.empty((pairs.rank_u.shape[0], 2))
    e = forces_chunked(pairs, f_nc, (e_lo, d_lo, s_off), True)[0]
    return e / pairs.alpha, _to_user_chunked(pairs, f_nc, d_lo, False)[0]


@inline
def _energy_chunked(pairs, plan, given):
    """:func:`_energy_entries` in the chunks of ``plan``, summed as :func:`_forces_chunked`
    sums its energy: the same bits as the energy of the threaded force kernels."""
    e_lo = plan[0]
    chunks = e_lo.shape[0] - 1
    part = np.zeros(chunks)
    for t in prange(chunks):
        part[t] = _energy_loop(pairs, e_lo[t], e_lo[t + 1], False, given)
    e = _energy_loop(pairs, e_lo[chunks], pairs.i_p.shape[0], True, given)
    total = 0.0
    for t in range(chunks):
        total += part[t]
    return total + e


@pjit
def energy_threaded(e_lo, d_lo, s_off, *fields):
    """:func:`energy` of ``PairView(*fields)`` in the chunks of a plan of its list."""
    pairs = PairView(*fields)
    if carries_overlaps(pairs):
        return _energy_chunked(pairs, (e_lo, d_lo, s_off), True) / pairs.alpha
    return _energy_chunked(pairs, (e_lo, d_lo, s_off), False) / pairs.alpha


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
    wxx, wyy, wxy = disc_virial(pairs.x_nc, f_nc, 0,
                                 0 if carries_overlaps(pairs) else f_nc.shape[0])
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


@inline
def _per_disc_loop(pairs, lo, hi, acc, spilling, own_hi, spill):
    """Entries ``lo..hi``: each pair's half energy, its force and its half virial
    ``D (x) f / 2`` added to its discs' rows of ``acc`` (N x 6: energy, fx, fy, wxx, wyy,
    wxy).  ``spilling`` (a constant), as :func:`_force_loop`: a disc ``j >= own_hi``
    gets its share in row ``j - own_hi`` of ``spill`` instead."""
    radius_n, k, alpha = pairs.radius_n, pairs.k, pairs.alpha
    overlap_p, vector_pc, given = pairs.overlap_p, pairs.vector_pc, carries_overlaps(pairs)
    for p in range(lo, hi):
        i, j, dx, dy = entry_vector(pairs, vector_pc, given, p)
        ea, c = _pair_terms(overlap_p, given, p, dx, dy, radius_n[i] + radius_n[j], k, alpha)
        half_e = 0.5 * ea / alpha
        fx = c * dx
        fy = c * dy
        hxx = 0.5 * dx * fx
        hyy = 0.5 * dy * fy
        hxy = 0.5 * dx * fy
        row, out = j, acc
        if spilling and j >= own_hi:
            row, out = j - own_hi, spill
        acc[i, 0] += half_e          # each sum in the order of the one-pass loop
        out[row, 0] += half_e
        out[row, 1] += fx
        out[row, 2] += fy
        acc[i, 1] -= fx
        acc[i, 2] -= fy
        acc[i, 3] += hxx
        acc[i, 4] += hyy
        acc[i, 5] += hxy
        out[row, 3] += hxx
        out[row, 4] += hyy
        out[row, 5] += hxy


@inline
def _per_disc_row(acc, q, u, energies, forces, virials):
    """Row ``q`` of ``acc`` (internal order) into row ``u`` of the outputs (user order)."""
    energies[u] = acc[q, 0]
    forces[u, 0] = acc[q, 1]
    forces[u, 1] = acc[q, 2]
    forces[u, 2] = 0.0
    virials[u, 0, 0] = acc[q, 3]
    virials[u, 1, 1] = acc[q, 4]
    virials[u, 0, 1] = acc[q, 5]
    virials[u, 1, 0] = acc[q, 5]


@jit
def per_disc(pairs):
    """Everything, per disc, in the user's order.

    Returns ``(energies (N), forces (N x 3), virials (N x 2 x 2))``.  Each pair
    gives half its energy and half its virial to each of its discs, so the
    per-disc values sum to the totals.
    """
    n = pairs.rank_u.shape[0]
    acc = np.zeros((n, 6))
    _per_disc_loop(pairs, 0, pairs.i_p.shape[0], acc, False, 0, acc)
    energies, forces, virials = np.empty(n), np.empty((n, 3)), np.empty((n, 2, 2))
    rank_u = pairs.rank_u
    for u in range(n):            # a gather: sequential writes (as to_user_order)
        _per_disc_row(acc, rank_u[u], u, energies, forces, virials)
    return energies, forces, virials


@pjit
def per_disc_threaded(e_lo, d_lo, s_off, *fields):
    """:func:`per_disc` of ``PairView(*fields)`` in the chunks of a
    :class:`~ase_granular.threads.ChunkPlan` of its list, as :func:`_forces_chunked`: each
    chunk adds its entries' shares to its own discs and spills the rest, the spills are
    added in chunk order, then the image entries serially; each chunk writes its own
    discs' rows in the user's order."""
    pairs = PairView(*fields)
    n = pairs.rank_u.shape[0]
    chunks = e_lo.shape[0] - 1
    acc = np.zeros((n, 6))
    spill = np.zeros((s_off[chunks], 6))
    for t in prange(chunks):
        _per_disc_loop(pairs, e_lo[t], e_lo[t + 1], acc, True, d_lo[t + 1],
                       spill[s_off[t]:s_off[t + 1]])
    add_spills(acc, spill, d_lo, s_off)
    _per_disc_loop(pairs, e_lo[chunks], pairs.i_p.shape[0], acc, False, 0, acc)
    energies, forces, virials = np.empty(n), np.empty((n, 3)), np.empty((n, 2, 2))
    order = pairs.order_n
    for t in prange(chunks):      # a scatter of each chunk's own rows (as _to_user_chunked)
        for q in range(d_lo[t], d_lo[t + 1]):
            _per_disc_row(acc, q, order[q], energies, forces, virials)
    return energies, forces, virials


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

    Gathers (sequential writes), which at large N beats scattering on one
    thread (the threaded kernels scatter: :func:`_to_user_chunked`).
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


# ------------------------------------------------------------------ serial or threaded
def _checked_plan(view, plan):
    if plan.d_lo[-1] != view.x_nc.shape[0] or plan.e_lo[-1] > view.i_p.shape[0]:
        raise ValueError("the chunk plan belongs to another list: take it from the view's own "
                         "NeighbourList.chunk_plan")
    return plan


def evaluate_energy(view, plan=None):
    """:func:`energy` of a view, in the chunks of ``plan`` (a
    :class:`~ase_granular.threads.ChunkPlan` of its list; None: serially)."""
    if plan is None:
        return energy_spread(*view)
    return energy_threaded(*_checked_plan(view, plan), *view)


def evaluate_energy_forces(view, plan=None):
    """:func:`energy_forces` of a view, in the chunks of ``plan`` (None: serially)."""
    if plan is None:
        return energy_forces_spread(*view)
    return energy_forces_threaded(*_checked_plan(view, plan), *view)


def evaluate_per_disc(view, plan=None):
    """:func:`per_disc` of a view, in the chunks of ``plan`` (None: serially)."""
    if plan is None:
        return per_disc_spread(*view)
    return per_disc_threaded(*_checked_plan(view, plan), *view)


def evaluate_energy_forces_stress(view, volume, plan=None):
    """:func:`energy_forces_stress` of a view, in the chunks of ``plan`` (None: serially)."""
    if plan is None:
        return energy_forces_stress_spread(volume, *view)
    return energy_forces_stress_threaded(*_checked_plan(view, plan), volume, *view)

r"""The package's linear algebra: one factorisation with its inertia, one CG, one pinned solve.

Layer: core, beside :mod:`ase_granular.ldl` (the compiled ``L D L^T``
kernels); no physics.  Every consumer (the elastic constants, the
vibrational modes, the preconditioner, Newton) takes its solves from here:

- :func:`factorise` returns a :class:`Factor`, ``A[q][:, q] = L D L^T`` with
  diagonal pivots, its inertia (``negative``, by Sylvester's law) and
  ``solve``; the compiled up-looking factorisation or SuperLU's supernodal
  one is chosen in this one place, by size (:data:`SUPERNODAL_FROM`);
- :func:`cg`, truncated preconditioned conjugate gradients with scipy's
  arguments and documented status codes;
- :func:`pin` and :func:`solve_translation_free`: a Hessian whose null space
  is the two translations, solved with one disc pinned;
- :func:`shift_below_spectrum` and :func:`lowest_eigenpairs`.

Derivations (the pin's Schur complement, the inertia count, CG's
truncation): ``docs/theory.md``, sections "The Hessian" and "Newton on the
exact Hessian".
"""
import math

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from .jit import jit
from .ldl import disc_ordering, ldl_numeric, ldl_solve, ldl_solve_into, ldl_symbolic, \
    permute_symmetric

#: from this many rows on, :func:`factorise` takes SuperLU's supernodal
#: factorisation, below it the compiled up-looking one (the crossover is
#: measured in ``docs/performance.md``, "Newton on the exact Hessian")
SUPERNODAL_FROM = 8192
#: residual ``||H u - b|| / ||b||`` above which :func:`solve_translation_free`
#: declares the backbone unstable
RESIDUAL_TOLERANCE = 1e-6
#: most rows for which the lowest eigenvalue of an unstable Hessian is found densely
_DENSE_EIGENVALUE_LIMIT = 4000


class UnstablePacking(RuntimeError):
    """The backbone Hessian has zero modes beyond the two translations, or negative eigenvalues."""


# ------------------------------------------------------------------ the factorisation
def _superlu_ldl(ptr, idx, val, q):
    """``L D L^T`` from SuperLU's supernodal ``L U`` of the ordered matrix (natural order,
    diagonal pivots, symmetric mode): for a symmetric matrix factorised without off-diagonal
    pivots ``U = D L^T``.  Returns ``(q, arrays, negative, breakdown)``, or None if SuperLU
    chose other pivots or orders (its permutations not one and the same)."""
    size = len(ptr) - 1
    B = scipy.sparse.csc_matrix((val, idx, ptr), shape=(size, size))
    B.sort_indices()
    try:
        lu = scipy.sparse.linalg.splu(B, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                                      options={"SymmetricMode": True})
    except RuntimeError:                        # exactly singular
        Lp = np.zeros(size + 1, np.int64)
        return q, (Lp, np.zeros(0, np.int64), np.zeros(0), np.zeros(size), q), 0, True
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    L = lu.L.tocsc()
    L.sort_indices()
    D = lu.U.diagonal().copy()
    keep = L.indices != np.repeat(np.arange(size), np.diff(L.indptr))   # drop the unit diagonal
    counts = np.add.reduceat(keep, L.indptr[:-1]) if size else np.zeros(0, np.int64)
    counts[np.diff(L.indptr) == 0] = 0
    Lp = np.zeros(size + 1, np.int64)
    np.cumsum(counts, out=Lp[1:])
    # SuperLU factorised B[perm][:, perm] (perm_c[k]: B's column k is column perm_c[k] there)
    order = np.empty(size, np.int64)
    order[lu.perm_c] = np.arange(size)
    total = q[order]
    finite = np.isfinite(D) & (D != 0.0)
    return (total, (Lp, L.indices[keep].astype(np.int64), L.data[keep], D, total),
            int((D < 0).sum()), not bool(finite.all()))


class Factor:
    """``A[q][:, q] = L D L^T`` of a symmetric matrix, with its inertia (:func:`factorise`).

    Attributes
    ----------
    arrays : tuple
        ``(Lp, Li, Lx, D, q)`` for :func:`ase_granular.ldl.ldl_solve_into`
        (compiled callers, and :func:`cg`).
    negative : int
        Negative pivots: the number of negative eigenvalues of ``A``
        (meaningful when ``breakdown`` is False).
    breakdown : bool
        A zero pivot was met (``A`` is singular, or indefinite in a way the
        unpivoted factorisation cannot pass); the factor cannot solve.
    nnz : int
        Entries of ``L`` below the diagonal.
    q : ndarray of int
        The order.
    method : {"ldl", "superlu"}
        Which factorisation made it.
    """

    __slots__ = ("arrays", "negative", "breakdown", "nnz", "q", "method")

    def __init__(self, arrays, negative, breakdown, method):
        self.arrays = arrays
        self.q = arrays[4]
        self.negative = int(negative)
        self.breakdown = bool(breakdown)
        self.nnz = int(arrays[0][-1])
        self.method = method

    @property
    def pivots(self):
        """The pivots ``D`` (in the factorised order)."""
        return self.arrays[3]

    @property
    def positive_definite(self):
        """True if every pivot is positive (``A`` is positive definite)."""
        return not self.breakdown and self.negative == 0

    def solve(self, b):
        """``A^-1 b`` for a vector ``b``, or for each column of a matrix ``b``."""
        if self.breakdown:
            raise ValueError("this factorisation broke down (a zero pivot): it cannot solve")
        b = np.ascontiguousarray(b, dtype=float)
        if b.ndim == 1:
            return ldl_solve(self.arrays, b)
        out = np.empty_like(b)
        for c in range(b.shape[1]):
            out[:, c] = ldl_solve(self.arrays, np.ascontiguousarray(b[:, c]))
        return out


def factorise(A, order=None, *, block=2, method="auto"):
    """The :class:`Factor` of the symmetric sparse ``A`` (both triangles stored).

    Parameters
    ----------
    A : scipy.sparse matrix
        Symmetric, square.
    order : ndarray of int, optional
        The order ``q`` (``A[q][:, q]`` is factorised); default minimum degree
        on the graph of ``block x block`` blocks
        (:func:`ase_granular.ldl.disc_ordering`).
    block : int
        Rows per disc: 2 for the package's Hessians and Newton matrices, 1
        for a matrix of one row a disc.
    method : {"auto", "ldl", "superlu"}
        ``"ldl"``: the compiled factorisation; ``"superlu"``: SuperLU's
        supernodal one in the same order, read as ``L D L^T`` (the compiled one
        if SuperLU pivots off the diagonal); ``"auto"``: the first below
        :data:`SUPERNODAL_FROM` rows, the second from there.
    """
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"factorise needs a square matrix, got shape {A.shape}")
    if method not in ("auto", "ldl", "superlu"):
        raise ValueError(f"method must be 'auto', 'ldl' or 'superlu', got {method!r}")
    A = scipy.sparse.csr_matrix(A)
    if method == "auto":
        method = "ldl" if A.shape[0] <= SUPERNODAL_FROM else "superlu"
    q = disc_ordering(A.indptr, A.indices, block) if order is None \
        else np.asarray(order, np.int64)
    ptr, idx, val = permute_symmetric(A.indptr, A.indices, A.data, q)
    if method == "superlu":
        factor = _superlu_ldl(ptr, idx, val, q)
        if factor is not None:
            q, arrays, negative, breakdown = factor
            return Factor(arrays, negative, breakdown, "superlu")
    parent, Lp = ldl_symbolic(ptr, idx)
    Li, Lx, D, negative, breakdown = ldl_numeric(ptr, idx, val, parent, Lp)
    return Factor((Lp, Li, Lx, D, q), negative, breakdown >= 0, "ldl")


# ------------------------------------------------------------------ conjugate gradients
#: :func:`cg`'s status codes: converged, out of iterations, non-positive curvature
CONVERGED, MAXITER, CURVATURE = 0, 1, 2
#: their names, by code
STATUS = ("converged", "maxiter", "curvature")


def cg(A, b, *, rtol=1e-5, atol=0.0, maxiter=None, M=None, row_atol=0.0):
    """Truncated preconditioned conjugate gradients on ``A x = b`` from ``x = 0``.

    Nocedal and Wright, *Numerical Optimization*, Algorithm 5.3, with the
    truncation of their Algorithm 7.1 (line search Newton-CG).

    Parameters
    ----------
    A : scipy.sparse matrix (CSR) or anything with ``A @ x``
    b : ndarray
    rtol, atol : float
        Stop once ``||b - A x|| <= max(rtol ||b||, atol)``, as scipy's ``cg``.
    maxiter : int, optional
        Default ``10 len(b)``.
    M : Factor or callable, optional
        The preconditioner ``r -> M^-1 r`` (a :class:`Factor` solves with
        its factorisation; default none).  With a :class:`Factor` and a CSR
        ``A``, the whole iteration runs in one compiled loop.
    row_atol : float
        Also stop once every disc's residual ``|(r_2q, r_2q+1)|`` is at most
        this (0: not used).

    Returns
    -------
    tuple
        ``(x, status, iterations)``; ``status`` :data:`CONVERGED` (0), :data:`MAXITER` (1) or
        :data:`CURVATURE` (2): a direction ``d`` with ``d^T A d <= 0`` was met,
        and ``x`` is the iterate before it (at the first iteration, the
        preconditioned ``M^-1 b``, a descent direction for a positive
        definite ``M``).
    """
    b = np.ascontiguousarray(b, dtype=float)
    maxiter = 10 * len(b) if maxiter is None else int(maxiter)
    tol = max(float(rtol) * float(np.sqrt(b @ b)), float(atol))
    if isinstance(M, Factor) and scipy.sparse.issparse(A) and A.format == "csr":
        x, iterations, status = _compiled_cg(A.indptr, A.indices, A.data, M.arrays, b, tol,
                                             maxiter, float(row_atol))
        return x, int(status), int(iterations)
    solve = (lambda r: r.copy()) if M is None else (M.solve if isinstance(M, Factor) else M)
    return _python_cg(A, b, solve, tol, maxiter, float(row_atol))


def _largest_row(r):
    """The largest disc residual ``|(r_2q, r_2q+1)|``."""
    rows = r.reshape(-1, 2)
    return float(np.sqrt(np.einsum("ij,ij->i", rows, rows).max(initial=0.0)))


def _python_cg(A, b, solve, tol, maxiter, row_tol):
    """:func:`cg` with any ``A @ x`` and preconditioner callable."""
    x = np.zeros_like(b)
    r = b.copy()
    z = solve(r)
    d = z.copy()
    rz = float(r @ z)
    for it in range(1, maxiter + 1):
        Ad = A @ d
        dAd = float(d @ Ad)
        if not dAd > 0.0:
            return (x if it > 1 else z), CURVATURE, it
        step = rz / dAd
        x += step * d
        r -= step * Ad
        if float(np.sqrt(r @ r)) <= tol or row_tol > 0.0 and _largest_row(r) <= row_tol:
            return x, CONVERGED, it
        if it == maxiter:
            break
        z = solve(r)
        rz_new = float(r @ z)
        d *= rz_new / rz
        d += z
        rz = rz_new
    return x, MAXITER, maxiter


@jit
def _compiled_cg(indptr, indices, data, factors, b, tol, maxiter, row_tol):
    """:func:`cg` in one compiled loop: ``A`` in CSR arrays, the preconditioner an
    ``L D L^T`` factor (:func:`ase_granular.ldl.ldl_solve_into`).  Returns
    ``(x, iterations, status)``."""
    n = b.shape[0]
    x = np.zeros(n)
    r = b.copy()
    z = np.empty(n)
    y = np.empty(n)
    d = np.empty(n)
    Ad = np.empty(n)
    ldl_solve_into(factors, r, y, z)
    rz = 0.0
    for i in range(n):
        d[i] = z[i]
        rz += r[i] * z[i]
    for it in range(1, maxiter + 1):
        dAd = 0.0
        for row in range(n):
            acc = 0.0
            for w in range(indptr[row], indptr[row + 1]):
                acc += data[w] * d[indices[w]]
            Ad[row] = acc
            dAd += d[row] * acc
        if not dAd > 0.0:
            if it == 1:
                return z, it, 2
            return x, it, 2
        step = rz / dAd
        rr = 0.0
        worst = 0.0
        for i in range(n):
            x[i] += step * d[i]
            r[i] -= step * Ad[i]
            rr += r[i] * r[i]
        for q in range(n // 2):
            worst = max(worst, r[2 * q] * r[2 * q] + r[2 * q + 1] * r[2 * q + 1])
        if math.sqrt(rr) <= tol or (row_tol > 0.0 and math.sqrt(worst) <= row_tol):
            return x, it, 0
        if it == maxiter:
            break
        ldl_solve_into(factors, r, y, z)
        rz_new = 0.0
        for i in range(n):
            rz_new += r[i] * z[i]
        beta = rz_new / rz
        for i in range(n):
            d[i] = z[i] + beta * d[i]
        rz = rz_new
    return x, maxiter, 1


# ------------------------------------------------------------------ the pinned solve
def pin(A, disc, value=None):
    """Add ``value I`` to the diagonal block of ``disc`` (rows ``2 disc, 2 disc + 1``), in place.

    For a Hessian ``H`` whose null space is the two translations this is
    pinning the disc: the result has the inertia of ``H`` with the disc's rows
    and columns deleted, plus two positive eigenvalues, and for a right-hand
    side orthogonal to the translations its solution is the pinned solution
    (``docs/theory.md``, "The two translations, and pinning one disc").  ``value`` defaults to the disc's mean diagonal stiffness
    (the largest diagonal entry of ``A`` if that is zero).  ``A`` must be CSR
    with both diagonal entries of the disc stored.  Returns ``value``.
    """
    if value is None:
        value = pin_value(A.diagonal(), disc)
    for row in (2 * disc, 2 * disc + 1):
        start, stop = A.indptr[row], A.indptr[row + 1]
        hit = np.flatnonzero(A.indices[start:stop] == row)
        if not len(hit):
            raise ValueError(f"pin: row {row} has no stored diagonal entry")
        A.data[start + hit[0]] += value
    return value


def pinned(H, disc=None):
    """A CSR copy of the Hessian ``H`` with disc ``disc`` pinned (:func:`pin`; default
    :func:`best_connected`): the matrix the package factorises for a translation-free
    solve or an inertia."""
    A = scipy.sparse.csr_matrix(H, copy=True)
    pin(A, best_connected(A) if disc is None else disc)
    return A


def pin_value(diagonal, disc):
    """The stiffness :func:`pin` adds: the disc's mean diagonal entry (else the largest, else 1)."""
    return 0.5 * float(diagonal[2 * disc] + diagonal[2 * disc + 1]) or \
        float(diagonal.max(initial=0.0)) or 1.0


def best_connected(A, excluded=None):
    """The disc with the most stored blocks in its rows (``excluded`` discs left out; -1: none).

    The pin of a translation-free solve: the best-connected disc leaves the
    best-conditioned reduced matrix.
    """
    blocks = np.diff(A.indptr)[0::2]
    if excluded is not None:
        if np.all(excluded):
            return -1
        blocks = np.where(excluded, -1, blocks)
    return int(np.argmax(blocks)) if len(blocks) else -1


def solve_translation_free(H, rhs, disc=None, *, check_stable=True):
    """Solve ``H u = rhs`` for a Hessian whose null space is the two translations.

    ``rhs`` (``2n`` rows, one column or more) must be orthogonal to the
    translations.  Disc ``disc`` (default :func:`best_connected`) is pinned
    (:func:`pin`, on a copy of ``H``) and the result factorised once
    (:func:`factorise`).  Raises :class:`UnstablePacking` if the residual
    ``|H u - rhs| / |rhs|`` exceeds :data:`RESIDUAL_TOLERANCE` (zero modes
    besides the translations) and, with ``check_stable``, if the factor has a
    negative pivot: ``H`` then has that many negative eigenvalues (a saddle).
    Returns ``u`` in the shape of ``rhs``.
    """
    size = H.shape[0]
    rhs = np.asarray(rhs, dtype=float)
    shape = rhs.shape
    rhs = rhs.reshape(size, -1)
    u = np.zeros_like(rhs)
    if size:
        factor = factorise(pinned(H, disc))
        if factor.breakdown:
            raise UnstablePacking("the backbone Hessian is singular: a zero pivot") from None
        if check_stable:
            _check_positive_definite(H, factor)
        u = factor.solve(rhs)
    norm = np.linalg.norm(rhs)
    residual = np.linalg.norm(H @ u - rhs)
    if not np.all(np.isfinite(u)) or residual > RESIDUAL_TOLERANCE * max(norm, 1e-300):
        raise UnstablePacking(f"H u = Xi has no accurate solution (relative residual "
                              f"{residual / max(norm, 1e-300):.2e}): the backbone has zero modes "
                              "beyond the translations (not relaxed, or not jammed)")
    return u.reshape(shape)


def _check_positive_definite(H, factor):
    """UnstablePacking unless ``H`` is positive definite but for the translations.

    ``factor`` factorises ``H`` with one disc pinned; its negative pivots count
    the negative eigenvalues of ``H``.  The lowest eigenvalue, of ``H``
    itself, is computed for the message only.
    """
    negative = factor.negative
    if negative == 0:
        return
    scale = float(np.abs(H.diagonal()).max())
    if H.shape[0] <= _DENSE_EIGENVALUE_LIMIT:
        values = scipy.linalg.eigh(H.toarray(), eigvals_only=True)
    else:
        values = lowest_eigenpairs(H, 3)[0]
    lowest = float(values.min())
    if lowest < -1e-10 * scale:
        raise UnstablePacking(
            f"the backbone Hessian has {negative} negative eigenvalue(s), the lowest "
            f"{lowest:.3e} ({lowest / scale:.2e} of its largest diagonal entry): the packing "
            "is a saddle of the energy, not a minimum, and its moduli mean nothing. Relax it "
            "to a minimum (perturb it slightly, then e.g. FIRE(atoms).run(fmax=...)), or pass "
            "check=False to compute the numbers anyway")
    raise UnstablePacking(
        f"the backbone Hessian is singular to rounding (lowest eigenvalue {lowest:.3e}, "
        f"{lowest / scale:.2e} of its largest diagonal entry): zero modes beyond the "
        "translations (not relaxed, not jammed, or rattlers kept)")


# ------------------------------------------------------------------ the lowest eigenpairs
def gershgorin_lower_bound(A):
    """``min_i (A_ii - sum_{j != i} |A_ij|)``: no eigenvalue of the symmetric ``A`` is below it."""
    A = scipy.sparse.csr_matrix(A)
    diagonal = A.diagonal()
    off = np.asarray(abs(A).sum(axis=1)).ravel() - np.abs(diagonal)
    return float(np.min(diagonal - off)) if A.shape[0] else 0.0


def shift_below_spectrum(A, sigma):
    """A shift ``s <= sigma`` below the spectrum of the symmetric ``A``, and the factor of ``A - s I``.

    ``sigma`` is kept if ``A - sigma I`` has no negative pivot (exact by the
    law of inertia).  Otherwise the lowest eigenvalue ``l`` is estimated
    (Lanczos, smallest algebraic) and ``s = l - gap`` tried with ``gap``
    growing tenfold until the count is 0, ending at the Gershgorin bound.
    Returns ``(s, factor, n_below)`` with ``n_below`` the number of
    eigenvalues below ``sigma`` (None if ``A - sigma I`` is exactly singular).
    """
    size = A.shape[0]
    identity = scipy.sparse.identity(size, format="csr")
    A = scipy.sparse.csr_matrix(A)
    scale = float(np.abs(A.diagonal()).max()) if size else 1.0
    scale = scale or 1.0
    floor = gershgorin_lower_bound(A) - 1e-8 * scale
    n_below, estimate, gap = None, None, max(abs(sigma), 1e-8 * scale)
    shift = sigma
    for attempt in range(40):
        factor = factorise(A - shift * identity)
        count = -1 if factor.breakdown else factor.negative   # breakdown: an eigenvalue there
        if attempt == 0 and count >= 0:
            n_below = count
        if count == 0:
            return shift, factor, n_below
        if shift <= floor:
            break
        if estimate is None:
            estimate = _lowest_estimate(A)
            gap = max(gap, 1e-3 * abs(estimate))
        else:
            gap *= 10.0
        shift = max(min(estimate, shift) - gap, floor)
    raise RuntimeError("no shift below the spectrum found (the factorisation is unstable)")


def _lowest_estimate(A):
    """The smallest algebraic eigenvalue of ``A``, roughly (Lanczos; Gershgorin if it fails)."""
    size = A.shape[0]
    v0 = np.random.default_rng(0).standard_normal(size)
    try:
        values = scipy.sparse.linalg.eigsh(A, k=1, which="SA", v0=v0, tol=1e-6,
                                           maxiter=1000,
                                           return_eigenvectors=False)
        return float(values.min())
    except scipy.sparse.linalg.ArpackNoConvergence as err:
        if len(err.eigenvalues):
            return float(np.min(err.eigenvalues))
    return gershgorin_lower_bound(A)


def lowest_eigenpairs(A, k, sigma=None):
    """The ``k`` lowest eigenvalues (ascending) and eigenvectors of the symmetric sparse ``A``.

    Negative eigenvalues included: ARPACK's shift-invert iterations about a
    shift proved to lie below every eigenvalue (:func:`shift_below_spectrum`,
    starting from ``sigma``, default ``-1e-8`` times the largest diagonal
    entry).  ``k < A.shape[0]``.
    """
    A = scipy.sparse.csr_matrix(A)
    scale = float(np.abs(A.diagonal()).max() or 1.0)
    if sigma is None:
        sigma = -1e-8 * scale
    shift, factor, _ = shift_below_spectrum(A, sigma)
    values, vecs = nearest_eigenpairs(A, k, shift, factor)
    if values.min() < shift - 1e-10 * scale:   # would mean a wrong inertia count
        raise RuntimeError(f"eigenvalue {values.min():.3e} below the shift {shift:.3e}")
    return values, vecs


def nearest_eigenpairs(A, k, shift, factor=None):
    """ARPACK's ``k`` eigenpairs nearest ``shift``, ascending (shift-invert mode).

    ``factor`` (optional) is the :class:`Factor` of ``A - shift I``; without
    it ARPACK factorises that matrix itself.
    """
    size = A.shape[0]
    inverse = None if factor is None else scipy.sparse.linalg.LinearOperator(
        (size, size), matvec=factor.solve, dtype=float)
    v0 = np.random.default_rng(0).standard_normal(size)
    values, vecs = scipy.sparse.linalg.eigsh(A, k=k, sigma=shift, which="LM", OPinv=inverse,
                                             v0=v0)
    order = np.argsort(values)
    return values[order], vecs[:, order]

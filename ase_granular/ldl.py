r"""Sparse symmetric ``L D L^T`` factorisation, compiled: the kernels of the Newton minimiser's solver.

Layer: core linear algebra, below :mod:`ase_granular.linalg` (which chooses
between these kernels and SuperLU and owns the inertia); no physics.  A
symmetric matrix ``A`` (CSR arrays; for a symmetric matrix CSR and CSC are
the same arrays) is factorised in a fill-reducing order ``q``, without
pivoting:

.. math:: A[q][:, q] = L D L^T, \qquad L \text{ unit lower triangular},
          \quad D \text{ diagonal},

by T. A. Davis's up-looking algorithm (ACM TOMS 31, 587, 2005): the
elimination tree and the column counts first (:func:`ldl_symbolic`), then row
``k`` of ``L`` from a sparse triangular solve along the tree
(:func:`ldl_numeric`), which reports the negative pivots and a zero pivot (a
breakdown).  The order (:func:`disc_ordering`) is minimum degree on the graph
of the discs, each disc's two rows kept together, so the 2 x 2 blocks stay
dense blocks of the factor.  Arrays: ``Lp, Li, Lx`` the strictly lower part
of ``L`` by columns, ``D`` the diagonal, ``q`` the order (row ``k`` of the
factorised matrix is row ``q[k]`` of ``A``), as :func:`ldl_solve_into` takes
them.  Why the negative pivots count the negative eigenvalues:
``docs/theory.md``, "Counting negative eigenvalues: Sylvester's law of
inertia"; why this factorisation: ``docs/linalg.md`` and
``docs/performance.md``, "Newton on the exact Hessian".
"""
import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .jit import inline, jit



@jit
def permute_symmetric(indptr, indices, data, q):
    """``B = A[q][:, q]`` of a CSR matrix (rows of ``B`` unsorted), as CSR arrays."""
    n = indptr.shape[0] - 1
    position = np.empty(n, np.int64)             # position[old] = new
    for k in range(n):
        position[q[k]] = k
    out_ptr = np.empty(n + 1, np.int64)
    out_ptr[0] = 0
    for i in range(n):
        row = q[i]
        out_ptr[i + 1] = out_ptr[i] + (indptr[row + 1] - indptr[row])
    out_idx = np.empty(out_ptr[n], np.int64)
    out_val = np.empty(out_ptr[n])
    for i in range(n):
        row = q[i]
        w_out = out_ptr[i]
        for w in range(indptr[row], indptr[row + 1]):
            out_idx[w_out] = position[indices[w]]
            out_val[w_out] = data[w]
            w_out += 1
    return out_ptr, out_idx, out_val


@jit
def ldl_symbolic(indptr, indices):
    """Elimination tree and column pointers of ``L`` for the pattern of a symmetric matrix.

    Davis's ``ldl_symbolic``: for each row ``k``, every entry ``A[k, i]``
    with ``i < k`` walks up the tree from ``i`` until a node already marked
    for ``k``; each node passed is a non-zero ``L[k, node]``, and a node
    without a parent gets ``k``.  Returns ``(parent, Lp)``.
    """
    n = indptr.shape[0] - 1
    parent = np.full(n, -1, np.int64)
    flag = np.empty(n, np.int64)
    count = np.zeros(n, np.int64)
    for k in range(n):
        flag[k] = k
        for w in range(indptr[k], indptr[k + 1]):
            i = indices[w]
            if i < k:
                while flag[i] != k:
                    if parent[i] == -1:
                        parent[i] = k
                    count[i] += 1
                    flag[i] = k
                    i = parent[i]
    Lp = np.empty(n + 1, np.int64)
    Lp[0] = 0
    for k in range(n):
        Lp[k + 1] = Lp[k] + count[k]
    return parent, Lp


@jit
def ldl_numeric(indptr, indices, data, parent, Lp):
    """``L D L^T`` of a symmetric matrix with the pattern given to :func:`ldl_symbolic`.

    Davis's ``ldl_numeric`` (up-looking): row ``k`` of ``L`` solves
    ``L[:k, :k] D[:k] l = A[:k, k]`` along the tree; then
    ``D[k] = A[k, k] - sum_i l_i**2 D[i]``.  Returns ``(Li, Lx, D, negative,
    breakdown)``: ``negative`` the number of ``D[k] < 0``, ``breakdown`` the
    first zero (or non-finite) pivot's row, or -1.
    """
    n = indptr.shape[0] - 1
    Li = np.empty(Lp[n], np.int64)
    Lx = np.empty(Lp[n])
    D = np.zeros(n)
    y = np.zeros(n)
    flag = np.empty(n, np.int64)
    pattern = np.empty(n, np.int64)
    filled = np.zeros(n, np.int64)
    negative = 0
    for k in range(n):
        top = n
        flag[k] = k
        for w in range(indptr[k], indptr[k + 1]):
            i = indices[w]
            if i <= k:
                y[i] += data[w]
                length = 0
                while flag[i] != k:
                    pattern[length] = i
                    length += 1
                    flag[i] = k
                    i = parent[i]
                while length > 0:
                    top -= 1
                    length -= 1
                    pattern[top] = pattern[length]
        d = y[k]
        y[k] = 0.0
        for t in range(top, n):
            i = pattern[t]
            yi = y[i]
            y[i] = 0.0
            end = Lp[i] + filled[i]
            for w in range(Lp[i], end):
                y[Li[w]] -= Lx[w] * yi
            lki = yi / D[i]
            d -= lki * yi
            Li[end] = k
            Lx[end] = lki
            filled[i] += 1
        D[k] = d
        if not (d != 0.0 and np.isfinite(d)):
            return Li, Lx, D, negative, k
        if d < 0.0:
            negative += 1
    return Li, Lx, D, negative, -1


@inline
def ldl_solve_into(factor, b, y, x):
    """``x = A^-1 b`` with ``factor = (Lp, Li, Lx, D, q)``; ``y`` is work space."""
    Lp, Li, Lx, D, q = factor
    n = b.shape[0]
    for k in range(n):
        y[k] = b[q[k]]
    for j in range(n):                           # L z = y
        yj = y[j]
        for w in range(Lp[j], Lp[j + 1]):
            y[Li[w]] -= Lx[w] * yj
    for j in range(n):                           # D w = z
        y[j] /= D[j]
    for j in range(n - 1, -1, -1):               # L^T v = w
        acc = y[j]
        for w in range(Lp[j], Lp[j + 1]):
            acc -= Lx[w] * y[Li[w]]
        y[j] = acc
    for k in range(n):
        x[q[k]] = y[k]


@jit
def ldl_solve(factor, b):
    """``A^-1 b`` (a new array) with ``factor = (Lp, Li, Lx, D, q)``."""
    x = np.empty_like(b)
    y = np.empty_like(b)
    ldl_solve_into(factor, b, y, x)
    return x


def disc_ordering(indptr, indices, block=2):
    """A fill-reducing order of the rows of a matrix made of ``block x block`` blocks.

    Minimum degree (SuperLU's ``MMD_AT_PLUS_A``) on the graph of the blocks
    (disc ``a`` is linked to ``b`` when a row of ``a`` has an entry in a
    column of ``b``), each block's rows kept together and in order.
    Returns ``q`` (int64), the rows in their new order.
    """
    n = (len(indptr) - 1) // block
    rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr)) // block
    graph = scipy.sparse.csc_matrix((np.ones(len(rows)), (rows, indices // block)),
                                    shape=(n, n))
    graph = graph + scipy.sparse.identity(n, format="csc") * (graph.sum() + 1.0)
    if n == 0:
        return np.zeros(0, np.int64)
    lu = scipy.sparse.linalg.splu(graph.tocsc(), permc_spec="MMD_AT_PLUS_A",
                                  diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    discs = np.empty(n, np.int64)
    discs[lu.perm_c] = np.arange(n)              # disc order: discs[new] = old
    return (block * discs[:, None] + np.arange(block)).ravel()

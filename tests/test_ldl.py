"""The compiled sparse L D L^T (ase_granular.ldl) against dense linear algebra."""
import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st

from ase_granular import GranularCalculator, random_packing
from ase_granular.ldl import disc_ordering, ldl_numeric, ldl_symbolic
from ase_granular.linalg import factorise

from reference import ldl_matrix


def block_matrix(n_discs, seed, shift, density=0.05):
    """A symmetric matrix of 2 x 2 blocks with a random disc graph, diagonally shifted."""
    rng = np.random.default_rng(seed)
    links = scipy.sparse.random(n_discs, n_discs, density=density, random_state=rng)
    links = ((links + links.T) > 0).astype(float)
    dense = np.zeros((2 * n_discs, 2 * n_discs))
    for a, b in zip(*links.nonzero()):
        if a < b:
            block = rng.normal(size=(2, 2))
            dense[2 * a:2 * a + 2, 2 * b:2 * b + 2] = block
            dense[2 * b:2 * b + 2, 2 * a:2 * a + 2] = block.T
    dense += np.diag(np.abs(dense).sum(axis=1) * shift + rng.uniform(0.1, 1.0, 2 * n_discs))
    return dense


def reconstructed(factor):
    """``A`` from its factor: ``A[q][:, q] = L D L^T``."""
    return ldl_matrix(factor.arrays)


@pytest.mark.parametrize("method", ["ldl", "superlu"])
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("shift", [1.0, 0.3, -0.2])
def test_factor_solve_and_inertia_against_dense(seed, shift, method):
    dense = block_matrix(40, seed, shift)
    factor = factorise(scipy.sparse.csr_matrix(dense), method=method)
    assert factor.method == method
    eigenvalues = np.linalg.eigvalsh(dense)
    assert not factor.breakdown
    assert np.allclose(reconstructed(factor), dense, rtol=0, atol=1e-10 * np.abs(dense).max())
    assert factor.negative == int((eigenvalues < 0).sum())          # Sylvester's law
    assert factor.positive_definite == bool(eigenvalues.min() > 0)
    b = np.random.default_rng(seed).normal(size=len(dense))
    x = factor.solve(b)
    assert np.allclose(x, np.linalg.solve(dense, b), rtol=1e-9, atol=1e-12)


def test_the_ordering_keeps_each_disc_s_rows_together_and_reduces_fill():
    atoms = random_packing(256, 0.9, seed=3)
    atoms.calc = GranularCalculator()
    H = atoms.calc.get_hessian(atoms) + scipy.sparse.identity(512, format="csr")
    H = scipy.sparse.csr_matrix(H)
    q = disc_ordering(H.indptr, H.indices)
    assert sorted(q) == list(range(512))
    assert np.array_equal(q[0::2] % 2, np.zeros(256)) and np.array_equal(q[1::2], q[0::2] + 1)
    ordered = factorise(H, q)
    discs = np.random.default_rng(0).permutation(256)
    shuffled = factorise(H, (2 * discs[:, None] + np.arange(2)).ravel())
    assert ordered.nnz < 0.5 * shuffled.nnz
    assert np.allclose(ordered.solve(np.ones(512)), shuffled.solve(np.ones(512)), rtol=1e-8)


def test_a_zero_pivot_is_a_breakdown_not_a_number():
    dense = np.array([[0.0, 1.0], [1.0, 0.0]])         # indefinite, zero leading pivot
    factor = factorise(scipy.sparse.csr_matrix(dense), np.arange(2), method="ldl")
    assert factor.breakdown and not factor.positive_definite
    with pytest.raises(ValueError, match="broke down"):
        factor.solve(np.ones(2))
    singular = scipy.sparse.csr_matrix(np.ones((2, 2)))
    for method in ("ldl", "superlu"):
        assert not factorise(singular, np.arange(2), method=method).positive_definite


def test_auto_takes_the_supernodal_factorisation_for_large_matrices():
    from ase_granular.linalg import SUPERNODAL_FROM
    small = scipy.sparse.identity(8, format="csr")
    large = scipy.sparse.identity(SUPERNODAL_FROM + 2, format="csr")
    assert factorise(small).method == "ldl"
    assert factorise(large).method == "superlu"
    assert np.array_equal(factorise(large).solve(np.arange(SUPERNODAL_FROM + 2.0)),
                          np.arange(SUPERNODAL_FROM + 2.0))
    with pytest.raises(ValueError, match="method"):
        factorise(small, method="cholmod")


def test_rejects_a_non_square_matrix():
    with pytest.raises(ValueError, match="square"):
        factorise(scipy.sparse.csr_matrix(np.ones((2, 3))))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 30), seed=st.integers(0, 2**31 - 1),
       shift=st.floats(-0.5, 2.0), density=st.floats(0.0, 0.5))
def test_symbolic_counts_are_the_factor_s_pattern(n, seed, shift, density):
    """The column counts of :func:`ldl_symbolic` are exactly the entries the numeric
    factorisation fills (every slot written once), for any pattern."""
    dense = block_matrix(n, seed, shift, density)
    A = scipy.sparse.csr_matrix(dense)
    A.sort_indices()
    parent, Lp = ldl_symbolic(A.indptr.astype(np.int64), A.indices.astype(np.int64))
    Li, Lx, D, negative, breakdown = ldl_numeric(A.indptr.astype(np.int64),
                                                 A.indices.astype(np.int64), A.data,
                                                 parent, Lp)
    if breakdown >= 0:
        return
    size = len(D)
    for j in range(size):
        rows = Li[Lp[j]:Lp[j + 1]]
        assert len(set(rows.tolist())) == len(rows) and np.all(rows > j)
    # the dense factor's non-zeros lie inside the symbolic pattern
    L = np.eye(size)
    for j in range(size):
        L[Li[Lp[j]:Lp[j + 1]], j] = Lx[Lp[j]:Lp[j + 1]]
    assert np.allclose((L * D) @ L.T, dense, rtol=0, atol=1e-8 * max(1.0, np.abs(dense).max()))
    assert negative == int((np.linalg.eigvalsh(dense) < -1e-12 * np.abs(dense).max()).sum()) \
        or np.abs(np.linalg.eigvalsh(dense)).min() < 1e-9

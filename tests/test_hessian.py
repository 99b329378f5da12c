"""The sparse Hessian: finite differences of the forces, structure, zero modes, modes."""
import numpy as np
import pytest
import scipy.linalg
from ase import Atoms

from ase_granular import GranularCalculator, random_packing
from ase_granular.analysis import rattler_mask
from ase_granular.hessian import hessian_matrix
from ase_granular.modes import density_of_states, translation_modes, vibrational_modes
from ase_granular.optimize import FIRE


def numerical_hessian(atoms, h=1e-6):
    """Central differences of the forces: ``H[:, 2q + c] = -dF / dx_qc`` (2N x 2N)."""
    n = len(atoms)
    pos0 = atoms.positions.copy()
    out = np.zeros((2 * n, 2 * n))
    for q in range(n):
        for c in range(2):
            forces = []
            for sign in (1.0, -1.0):
                pos = pos0.copy()
                pos[q, c] += sign * h
                atoms.positions = pos
                forces.append(atoms.get_forces()[:, :2].ravel())
            out[:, 2 * q + c] = -(forces[0] - forces[1]) / (2 * h)
    atoms.positions = pos0
    return out


def overlaps(atoms):
    """``r_i + r_j - d`` of every listed pair with i != j (any sign)."""
    calc = atoms.calc
    pv = calc.pair_view(atoms)
    s = pv.x_nc @ np.linalg.inv(pv.cell)
    D = (s[pv.j_p] - s[pv.i_p] + pv.shift_sc[pv.image_p]) @ pv.cell
    other = pv.i_p != pv.j_p
    return (pv.radius_n[pv.i_p] + pv.radius_n[pv.j_p] - np.linalg.norm(D, axis=1))[other]


def relaxed_packing(n, phi, seed, alpha=2.0):
    atoms = random_packing(n, phi, seed=seed)
    atoms.calc = GranularCalculator(alpha=alpha)
    assert FIRE(atoms, logfile=None).run(fmax=1e-12, steps=10 ** 6)
    return atoms


@pytest.mark.parametrize("alpha", [2.0, 2.5, 3.3])
@pytest.mark.parametrize("n,phi,tilt,seed", [(18, 1.0, 0.0, 3), (16, 0.95, 0.37, 5),
                                             (12, 1.1, -2.6, 2)])
def test_hessian_is_minus_force_jacobian(n, phi, tilt, seed, alpha):
    """Random overlapping packings, square and sheared (tilt beyond the reduced range)."""
    atoms = random_packing(n, phi, tilt=tilt, seed=seed)
    atoms.calc = GranularCalculator(alpha=alpha)
    h = 1e-6
    # no pair within 100 h of contact: the difference quotient then sees no contact change
    assert np.abs(overlaps(atoms)).min() > 100 * h
    H = hessian_matrix(atoms.calc, atoms)
    assert H.shape == (2 * n, 2 * n)
    dense = H.toarray()
    numeric = numerical_hessian(atoms, h)
    err = np.abs(dense - numeric).max() / np.abs(dense).max()
    assert err < 1e-6, err
    assert np.array_equal(dense, dense.T)


def test_tangential_term_is_included():
    """Dropping the -f/d (I - n n) term changes the Hessian by more than the FD error."""
    atoms = random_packing(16, 1.05, seed=11)
    atoms.calc = GranularCalculator(alpha=2.0)
    dense = hessian_matrix(atoms.calc, atoms).toarray()
    numeric = numerical_hessian(atoms)
    # harmonic: the normal part alone is k n n^T per contact; rebuild it from the list
    pv = atoms.calc.pair_view(atoms)
    normal_only = np.zeros_like(dense)
    i_u, j_u = pv.user_pairs()
    s = pv.x_nc @ np.linalg.inv(pv.cell)
    D = (s[pv.j_p] - s[pv.i_p] + pv.shift_sc[pv.image_p]) @ pv.cell
    d = np.linalg.norm(D, axis=1)
    for a, b, vec, dist, sig in zip(i_u, j_u, D, d, pv.radius_n[pv.i_p] + pv.radius_n[pv.j_p]):
        if a == b or dist >= sig:
            continue
        K = np.outer(vec, vec) / dist ** 2
        for p, q, sign in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
            normal_only[2 * p:2 * p + 2, 2 * q:2 * q + 2] += sign * K
    scale = np.abs(dense).max()
    assert np.abs(dense - numeric).max() / scale < 1e-7
    assert np.abs(normal_only - numeric).max() / scale > 1e-3


def test_three_dimensional_layout():
    atoms = random_packing(10, 1.0, tilt=0.2, seed=1)
    atoms.calc = GranularCalculator(alpha=2.5)
    H2 = hessian_matrix(atoms.calc, atoms).toarray()
    H3 = hessian_matrix(atoms.calc, atoms, ndim=3)
    assert H3.shape == (30, 30)
    H3 = H3.toarray()
    xy = np.arange(30).reshape(10, 3)[:, :2].ravel()
    assert np.array_equal(H3[np.ix_(xy, xy)], H2)
    assert not H3[2::3].any() and not H3[:, 2::3].any()
    with pytest.raises(ValueError):
        hessian_matrix(atoms.calc, atoms, ndim=1)


def test_canonical_csr_and_repeated_pairs_through_two_images():
    """A narrow cell where a pair touches through two images and discs touch themselves."""
    atoms = Atoms(numbers=[0, 0, 0], positions=[[0.1, 0.2, 0], [0.55, 0.3, 0], [0.3, 1.1, 0]],
                  cell=[[1.0, 0, 0], [0.3, 2.0, 0], [0, 0, 1]], pbc=(True, True, False))
    atoms.arrays["radius"] = np.array([0.5, 0.6, 0.55])
    atoms.calc = GranularCalculator(alpha=2.5, skin=0.1)
    pv = atoms.calc.pair_view(atoms)
    i_u, j_u = pv.user_pairs()
    s = pv.x_nc @ np.linalg.inv(pv.cell)
    D = (s[pv.j_p] - s[pv.i_p] + pv.shift_sc[pv.image_p]) @ pv.cell
    touching = np.linalg.norm(D, axis=1) < pv.radius_n[pv.i_p] + pv.radius_n[pv.j_p]
    pairs = [tuple(sorted(p)) for p in zip(i_u[touching], j_u[touching])]
    assert any(a == b for a, b in pairs)                       # a self-image contact
    assert len(set(p for p in pairs if p[0] != p[1])) < sum(p[0] != p[1] for p in pairs)
    H = hessian_matrix(atoms.calc, atoms)
    assert H.has_canonical_format
    check = H.copy()
    check.has_sorted_indices = False
    check.sort_indices()
    check.sum_duplicates()
    assert np.array_equal(check.indices, H.indices) and np.array_equal(check.indptr, H.indptr)
    err = np.abs(H.toarray() - numerical_hessian(atoms)).max() / np.abs(H.toarray()).max()
    assert err < 1e-6, err


def test_rows_short_and_long_are_sorted():
    """Rows of up to 7 contacts go through a sorting network, longer ones through a
    loop: a dense packing with both gives canonical CSR rows in user column order."""
    atoms = random_packing(40, 1.4, tilt=0.3, seed=6)
    atoms.calc = GranularCalculator()
    H = hessian_matrix(atoms.calc, atoms)
    blocks = np.diff(H.indptr)[0::2] // 2 - 1              # contacts per row (distinct columns)
    assert blocks.min() <= 7 < blocks.max()
    check = H.copy()
    check.has_sorted_indices = False
    check.sort_indices()
    check.sum_duplicates()
    assert np.array_equal(check.indices, H.indices) and np.array_equal(check.indptr, H.indptr)
    assert np.array_equal(check.data, H.data)


def test_self_image_contact_has_no_hessian():
    """One disc wider than its cell: energy and stress from itself, but no stiffness."""
    atoms = Atoms(numbers=[0], positions=[[0.2, 0.3, 0]],
                  cell=[[0.9, 0, 0], [0.2, 0.95, 0], [0, 0, 1]], pbc=(True, True, False))
    atoms.arrays["radius"] = np.array([0.5])
    atoms.calc = GranularCalculator(alpha=2.0)
    assert atoms.get_potential_energy() > 0 and atoms.get_stress()[0] < 0
    H = hessian_matrix(atoms.calc, atoms)
    assert H.shape == (2, 2) and not H.toarray().any()


def test_contact_onset_and_soft_exponents():
    """delta = 0 contributes nothing; below alpha = 2 the normal stiffness
    k (alpha - 1) delta**(alpha - 2) is large but exact."""
    cell = [[10.0, 0, 0], [0, 10.0, 0], [0, 0, 1]]
    for gap, alpha in ((0.0, 1.5), (1e-8, 1.5), (1e-3, 2.0)):
        atoms = Atoms(numbers=[0, 0], positions=[[1, 1, 0], [2.0 - gap, 1, 0]], cell=cell,
                      pbc=(True, True, False))
        atoms.arrays["radius"] = np.array([0.5, 0.5])
        atoms.calc = GranularCalculator(k=2.0, alpha=alpha)
        delta = 1.0 - np.linalg.norm(atoms.positions[1] - atoms.positions[0])
        H = hessian_matrix(atoms.calc, atoms).toarray()
        if gap == 0.0:
            assert delta <= 0.0 and not H.any()
            continue
        stiffness = 2.0 * (alpha - 1) * delta ** (alpha - 2)
        tangential = -2.0 * delta ** (alpha - 1) / (1 - delta)
        np.testing.assert_allclose(H[0, 0], stiffness, rtol=1e-12)
        np.testing.assert_allclose(H[1, 1], tangential, rtol=1e-12)
        np.testing.assert_allclose(H[0, 2], -stiffness, rtol=1e-12)


def test_subset_equals_hessian_of_the_smaller_packing():
    atoms = random_packing(14, 1.0, seed=4)
    atoms.calc = GranularCalculator(alpha=2.5)
    keep = np.ones(14, dtype=bool)
    keep[[2, 7, 8]] = False
    sub = atoms[keep]
    sub.calc = GranularCalculator(alpha=2.5)
    expected = hessian_matrix(sub.calc, sub).toarray()
    np.testing.assert_array_equal(hessian_matrix(atoms.calc, atoms, discs=keep).toarray(),
                                  expected)
    np.testing.assert_array_equal(
        hessian_matrix(atoms.calc, atoms, discs=np.flatnonzero(keep)).toarray(), expected)


def test_user_order_permutes_rows_and_columns():
    atoms = random_packing(20, 1.0, tilt=0.1, seed=8)
    atoms.calc = GranularCalculator(alpha=2.0)
    perm = np.random.default_rng(0).permutation(20)
    other = atoms[perm]
    other.calc = GranularCalculator(alpha=2.0)
    rows = np.stack([2 * perm, 2 * perm + 1], axis=1).ravel()
    a = hessian_matrix(atoms.calc, atoms).toarray()[np.ix_(rows, rows)]
    b = hessian_matrix(other.calc, other).toarray()
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-13 * np.abs(a).max())


def test_stable_packing_has_exactly_two_zero_modes():
    atoms = relaxed_packing(32, 0.9, seed=1)
    rattlers = rattler_mask(atoms)
    H = hessian_matrix(atoms.calc, atoms, discs=~rattlers)
    values = scipy.linalg.eigvalsh(H.toarray())
    scale = values.max()
    assert values.min() > -1e-10 * scale                      # a minimum: no unstable mode
    assert np.count_nonzero(np.abs(values) < 1e-10 * scale) == 2
    assert np.sort(values)[2] > 1e-5 * scale
    T = translation_modes(H.shape[0] // 2)
    assert np.abs(H @ T).max() < 1e-12 * scale


def test_vibrational_modes_dense_and_sparse_agree():
    atoms = relaxed_packing(48, 0.88, seed=2)
    dense = vibrational_modes(atoms)
    n_stable = len(dense.discs)
    assert len(dense) == 2 * n_stable - 2 and dense.dropped == 2
    assert dense.eigenvalues.min() > 0
    low = vibrational_modes(atoms, n_modes=6, vectors=True)
    np.testing.assert_allclose(low.eigenvalues, dense.eigenvalues[:6], rtol=1e-8)
    H = hessian_matrix(atoms.calc, atoms, discs=low.discs)
    residual = H @ low.vectors - low.vectors * low.eigenvalues
    assert np.abs(residual).max() < 1e-8 * dense.eigenvalues.max()
    # equal masses m: eigenvalues scale as 1/m
    heavy = vibrational_modes(atoms, masses=np.full(len(atoms), 4.0))
    np.testing.assert_allclose(heavy.eigenvalues, dense.eigenvalues / 4.0, rtol=1e-9,
                               atol=1e-12)
    centres, density = density_of_states(dense.frequencies, bins=20)
    assert len(centres) == 20
    np.testing.assert_allclose(np.sum(density) * (centres[1] - centres[0]), 1.0, rtol=1e-12)


def test_calculator_method():
    calc = GranularCalculator(alpha=2.5)
    atoms = random_packing(12, 1.0, seed=3)
    atoms.calc = calc
    np.testing.assert_array_equal(calc.get_hessian(atoms).toarray(),
                                  hessian_matrix(calc, atoms).toarray())
    assert calc.get_hessian(atoms, ndim=3).shape == (36, 36)

"""Issue 13, items 5 and 10: extxyz headers and columns; moduli and modes of states where
they mean nothing (unrelaxed, perturbed, saddles)."""
import ase.io
import numpy as np
import pytest
import scipy.linalg
from ase import Atoms

from ase_granular import GranularCalculator, random_packing
from ase_granular.analysis import contact_network, rattler_mask, rattlers
from ase_granular.elasticity import (FORCE_BALANCE_TOLERANCE, NotRelaxed, UnstablePacking,
                                     elastic_constants, force_balance)
from ase_granular.hessian import hessian_matrix
from ase_granular.io import read_packing, write_packing
from ase_granular.linalg import factorise
from ase_granular.modes import translation_modes, vibrational_modes
from ase_granular.optimize import FIRE


# ------------------------------------------------------------------ extxyz (item 10)
def _small_packing():
    atoms = random_packing(6, 0.6, seed=4)
    atoms.arrays["radius"] *= 1.0 + 1e-9 * np.arange(6)
    return atoms


@pytest.mark.parametrize("key,value", [
    ("note", "line one\nline two"),          # ends the header: the file cannot be read
    ("note", "a\r\nb"),
    ("note", "tab\tseparated"),              # splits the item in two
    ("path", "C:\\data\\p.extxyz"),          # backslashes are escapes
    ("note", ""),                            # swallows the next item
    ("note", None),                          # comes back as True
    ("version", "1.5"),                      # comes back as a float
    ("flag", "T"),                           # comes back as a bool
    ("k=ey", 1.0),                           # splits the key
    ("energy", 1.0),                         # taken by the reader as a calculator result
    ("z", 1j),                               # skipped by ASE's writer
])
def test_write_packing_refuses_info_the_header_cannot_carry(tmp_path, key, value):
    atoms = _small_packing()
    atoms.info.update(target_pressure=1e-3, **{key: value})
    path = tmp_path / "p.extxyz"
    with pytest.raises(ValueError, match=rf"atoms\.info\[{key!r}\]".replace("=", r"\=")) as err:
        write_packing(path, atoms)
    assert "extxyz header" in str(err.value)
    assert not path.exists()                 # refused before the file is opened


def test_newline_refusal_names_the_fix(tmp_path):
    atoms = _small_packing()
    atoms.info["note"] = "a\nb"
    with pytest.raises(ValueError, match="line breaks"):
        write_packing(tmp_path / "p.extxyz", atoms)


def test_info_the_header_carries_comes_back_exactly(tmp_path):
    atoms = _small_packing()
    info = {"label": 'jammed at p=1e-3, "seed" 4', "quote": "it's", "eq": "a=b", "uni": "é",
            "brace": "{x}", "p": 1e-3 / 3, "n": 7, "ok": True, "nan": float("nan"),
            "vec": np.array([0.1, 1 / 3]), "ints": [1, 2], "words": ["ab", "cd"],
            "key with space": 2.5}
    atoms.info.update(info)
    path = tmp_path / "p.extxyz"
    write_packing(path, atoms)
    for back in (ase.io.read(path), read_packing(path)):
        assert set(back.info) == set(info)
        for key, value in info.items():
            got = back.info[key]
            if isinstance(value, str):
                assert isinstance(got, str) and got == value
            else:
                np.testing.assert_array_equal(np.asarray(got), np.asarray(value))
        assert np.array_equal(back.positions, atoms.positions)
        assert np.array_equal(back.arrays["radius"], atoms.arrays["radius"])


def test_no_discs_round_trip(tmp_path):
    atoms = Atoms(cell=[2.0, 3.0, 1.0], pbc=(True, True, False))
    atoms.arrays["radius"] = np.zeros(0)
    path = tmp_path / "empty_cell.extxyz"
    write_packing(path, atoms)
    back = read_packing(path)
    assert len(back) == 0 and np.array_equal(back.cell.array, atoms.cell.array)


@pytest.mark.parametrize("content", ["", "\n", "  \n\n"])
def test_read_packing_of_an_empty_file(tmp_path, content):
    path = tmp_path / "nothing.extxyz"
    path.write_text(content)
    with pytest.raises(ValueError, match=r"nothing\.extxyz: empty file, no configuration"):
        read_packing(path)


def test_read_packing_index_out_of_range(tmp_path):
    path = tmp_path / "p.extxyz"
    write_packing(path, _small_packing())
    with pytest.raises(ValueError, match="no configuration at index 3"):
        read_packing(path, index=3)


_HEADER = ('Lattice="2.0 0.0 0.0 0.0 2.0 0.0 0.0 0.0 1.0" '
           'Properties=species:S:1:pos:R:3:radius:{kind}:{ncol} pbc="T T F"')


@pytest.mark.parametrize("kind,ncol,values", [
    ("S", 1, ["0.5", "abc"]),               # strings
    ("S", 1, ["0.5", "0.25"]),              # strings, even numeric-looking ones
    ("L", 1, ["T", "F"]),                   # booleans
    ("R", 2, ["0.5 0.5", "0.5 0.5"]),       # two values per disc
])
def test_read_packing_refuses_a_non_numeric_radius_column(tmp_path, kind, ncol, values):
    path = tmp_path / "bad.extxyz"
    rows = [f"X {0.1 + i} 0.2 0.0 {v}" for i, v in enumerate(values)]
    path.write_text("2\n" + _HEADER.format(kind=kind, ncol=ncol) + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(ValueError, match="column 'radius'"):
        read_packing(path)


def test_read_packing_makes_an_integer_radius_column_float(tmp_path):
    path = tmp_path / "int.extxyz"
    path.write_text("2\n" + _HEADER.format(kind="I", ncol=1)
                    + "\nX 0.1 0.2 0.0 1\nX 1.1 1.2 0.0 2\n")
    atoms = read_packing(path)
    assert atoms.arrays["radius"].dtype == np.float64
    np.testing.assert_array_equal(atoms.arrays["radius"], [1.0, 2.0])
    atoms.calc = GranularCalculator()
    assert np.isfinite(atoms.get_potential_energy())


# ------------------------------------------------------------------ saddles (item 5)
def square_lattice(n=6, a=0.95, radius=0.5):
    """An n x n square lattice of touching-and-compressed discs (overlap 2 r - a).

    Force-balanced by symmetry but a saddle: with only the 4 nearest contacts
    (the diagonal a sqrt(2) exceeds a diameter) a transverse shift of a row or
    column meets only the contacts' negative tangential stiffness phi'/d, so
    the Hessian has negative eigenvalues (the lattice buckles).
    """
    x, y = np.meshgrid(np.arange(n), np.arange(n))
    positions = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)] * a + 0.1
    atoms = Atoms(numbers=[0] * (n * n), positions=positions, cell=[n * a, n * a, 1.0],
                  pbc=(True, True, False))
    atoms.arrays["radius"] = np.full(n * n, radius)
    atoms.calc = GranularCalculator()
    return atoms


def force_balanced_saddle(n=6, seed=0):
    """A generic saddle: a square lattice with radii spread by +-2 % and positions jiggled by
    1 % of a diameter, brought back to force balance by Newton's method on F = 0 (steps
    H^+ F, which converge to the nearby stationary point, a saddle, since H is regular there
    apart from the translations).  Its negative eigenvalues are no longer degenerate."""
    rng = np.random.default_rng(seed)
    atoms = square_lattice(n)
    atoms.arrays["radius"] = 0.5 * (1.0 + 0.02 * rng.uniform(-1, 1, n * n))
    atoms.positions += 0.01 * rng.uniform(-1, 1, atoms.positions.shape) * [1, 1, 0]
    for _ in range(30):
        forces = atoms.get_forces()[:, :2].ravel()
        if np.abs(forces).max() < 1e-14:
            break
        H = hessian_matrix(atoms.calc, atoms).toarray()
        step = scipy.linalg.lstsq(H, forces)[0].reshape(-1, 2)
        atoms.positions = atoms.positions + np.c_[step, np.zeros(n * n)]
    assert np.abs(atoms.get_forces()).max() < 1e-13
    assert not rattler_mask(atoms).any()
    return atoms


def _dense_spectrum_without_translations(atoms):
    values = scipy.linalg.eigh(hessian_matrix(atoms.calc, atoms).toarray(), eigvals_only=True)
    translations = np.argsort(np.abs(values))[:2]
    assert np.sort(np.abs(values))[2] > 1e-6 * np.abs(values).max()   # no other zero mode
    return np.delete(values, translations)


@pytest.mark.parametrize("k", [1, 3, 9, 10, 11, 14])
def test_vibrational_modes_returns_the_lowest_modes_of_a_saddle(k):
    atoms = force_balanced_saddle()
    reference = _dense_spectrum_without_translations(atoms)
    negative = np.count_nonzero(reference < 0)
    assert negative >= 4
    low = vibrational_modes(atoms, n_modes=k, vectors=True)
    assert len(low) == k and low.dropped == 2
    scale = np.abs(reference).max()
    np.testing.assert_allclose(low.eigenvalues, reference[:k], rtol=0, atol=1e-10 * scale)
    H = hessian_matrix(atoms.calc, atoms, discs=low.discs)
    assert np.abs(H @ low.vectors - low.vectors * low.eigenvalues).max() < 1e-9 * scale
    # the translations are not among them, whatever k
    assert np.abs(translation_modes(len(atoms)).T @ low.vectors).max() < 1e-6


def test_vibrational_modes_lowest_with_translations_and_masses():
    atoms = force_balanced_saddle(seed=1)
    H = hessian_matrix(atoms.calc, atoms).toarray()
    values = scipy.linalg.eigh(H, eigvals_only=True)
    negative = np.count_nonzero(values < -1e-10)
    # translations kept: the zero modes follow the negative ones
    low = vibrational_modes(atoms, n_modes=negative + 2, drop_translations=False)
    np.testing.assert_allclose(low.eigenvalues, values[:negative + 2], atol=1e-10)
    assert np.abs(low.eigenvalues[-2:]).max() < 1e-10
    masses = np.linspace(1.0, 3.0, len(atoms))
    w = np.repeat(masses ** -0.5, 2)
    dynamical = scipy.linalg.eigh(w[:, None] * H * w[None, :], eigvals_only=True)
    heavy = vibrational_modes(atoms, n_modes=3, masses=masses)
    np.testing.assert_allclose(heavy.eigenvalues, dynamical[:3], atol=1e-10)


def test_vibrational_modes_of_the_buckling_square_lattice():
    """Degenerate negative eigenvalues (the symmetric lattice): still the lowest ones."""
    atoms = square_lattice(8)
    reference = _dense_spectrum_without_translations(atoms)
    low = vibrational_modes(atoms, n_modes=6)
    np.testing.assert_allclose(low.eigenvalues, reference[:6], atol=1e-10)
    assert low.eigenvalues[0] < 0


# ------------------------------------------------------------------ moduli (item 5)
def _relaxed(n=64, phi=0.9, seed=0, fmax=1e-12):
    atoms = random_packing(n, phi, seed=seed)
    atoms.calc = GranularCalculator()
    assert FIRE(atoms, logfile=None).run(fmax=fmax, steps=10 ** 6)
    return atoms


def _moved(atoms, scale, seed=0):
    out = atoms.copy()
    out.calc = GranularCalculator(**atoms.calc.parameters)
    out.positions += scale * np.random.default_rng(seed).normal(size=out.positions.shape) \
        * [1, 1, 0]
    return out


def test_elastic_constants_refuses_an_unrelaxed_packing():
    atoms = random_packing(64, 0.9, seed=0)
    atoms.calc = GranularCalculator()
    with pytest.raises(NotRelaxed, match=r"not in mechanical equilibrium.*median contact "
                                         r"force.*Relax the packing first, e\.g\. FIRE"):
        elastic_constants(atoms)
    assert issubclass(NotRelaxed, ValueError)
    elastic_constants(atoms, check=False)           # the numbers, if asked for


@pytest.mark.parametrize("scale", [1e-3, 1e-4])
def test_elastic_constants_refuses_a_perturbed_packing(scale):
    atoms = _relaxed()
    moved = _moved(atoms, scale)
    network = contact_network(moved)
    balance = force_balance(network, ~rattlers(network))
    assert balance.ratio > FORCE_BALANCE_TOLERANCE
    with pytest.raises(NotRelaxed, match=f"{balance.ratio:.3g} times the median"):
        elastic_constants(moved)
    # the tolerance is the user's: loose enough, the numbers come
    elastic_constants(moved, force_tolerance=2 * balance.ratio)


def test_force_balance_is_the_calculators_force_over_the_median_contact_force():
    atoms = _moved(_relaxed(32, 0.88, seed=3), 1e-4, seed=1)
    network = contact_network(atoms)
    balance = force_balance(network)                # every disc, every contact
    forces = np.linalg.norm(atoms.get_forces(), axis=1)
    np.testing.assert_allclose(balance.residual, forces.max(), rtol=1e-10)
    assert balance.disc == int(np.argmax(forces))
    assert balance.median_force == np.median(network.force)


def test_well_relaxed_packings_pass_the_checks():
    atoms = _relaxed()
    reference = elastic_constants(atoms)
    # a tiny residual (1e-9 of a diameter) passes and barely moves the moduli
    close = elastic_constants(_moved(atoms, 1e-9))
    assert abs(close.G / reference.G - 1) < 1e-5
    # a residual of 1e-4 of the typical contact force, as jam() leaves, passes
    loose = random_packing(64, 0.9, seed=0)
    loose.calc = GranularCalculator()
    median = np.median(contact_network(atoms).force)
    assert FIRE(loose, logfile=None).run(fmax=1e-4 * median, steps=10 ** 6)
    assert abs(elastic_constants(loose).G / reference.G - 1) < 1e-3


@pytest.mark.parametrize("build", [square_lattice, force_balanced_saddle],
                         ids=["square_lattice", "newton_saddle"])
def test_elastic_constants_refuses_a_force_balanced_saddle(build):
    atoms = build()
    assert np.abs(atoms.get_forces()).max() < 1e-13          # balanced: passes that check
    values = _dense_spectrum_without_translations(atoms)
    negative = int(np.count_nonzero(values < 0))
    assert negative > 0
    with pytest.raises(UnstablePacking, match=rf"has {negative} negative eigenvalue\(s\), the "
                                              rf"lowest {values.min():.3e}.*saddle"):
        elastic_constants(atoms)
    assert elastic_constants(atoms, check=False).G < 0       # what it returned before


def test_lowest_pivots_count_the_negative_eigenvalues_with_a_disc_pinned():
    """Sylvester: the pinned LU's negative pivots = the negative eigenvalues of H."""
    for atoms in (force_balanced_saddle(seed=2), _relaxed(32, 0.9, seed=1)):
        keep = ~rattler_mask(atoms)
        H = hessian_matrix(atoms.calc, atoms, discs=keep)
        values = scipy.linalg.eigh(H.toarray(), eigvals_only=True)
        scale = np.abs(values).max()
        for pin in (0, 5):
            free = np.ones(H.shape[0], dtype=bool)
            free[2 * pin:2 * pin + 2] = False
            lu = factorise(H[free][:, free])
            assert lu.negative == np.count_nonzero(values < -1e-10 * scale)


def test_lowest_modes_do_not_trust_the_estimate_of_the_lowest_eigenvalue(monkeypatch):
    """The shift is proved below the spectrum by the inertia count, whatever Lanczos said."""
    import ase_granular.linalg as linalg
    atoms = force_balanced_saddle()
    reference = _dense_spectrum_without_translations(atoms)
    for wrong in (1.0, 0.0, -1e-6, 0.5 * reference[0]):
        monkeypatch.setattr(linalg, "_lowest_estimate", lambda A, wrong=wrong: wrong)
        low = vibrational_modes(atoms, n_modes=3)
        np.testing.assert_allclose(low.eigenvalues, reference[:3], atol=1e-10)
    shift, lu, below = linalg.shift_below_spectrum(hessian_matrix(atoms.calc, atoms), -1e-8)
    assert shift < reference[0] and below == np.count_nonzero(reference < 0)
    assert lu.negative == 0


@pytest.mark.parametrize("name", ["my column", "a:b", 'q"', "pos"])
def test_write_packing_refuses_a_column_name_the_header_cannot_carry(tmp_path, name):
    atoms = _small_packing()
    atoms.arrays[name] = np.arange(len(atoms), dtype=float)
    path = tmp_path / "p.extxyz"
    with pytest.raises(ValueError, match="per-disc array"):
        write_packing(path, atoms)
    assert not path.exists()

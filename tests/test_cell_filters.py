"""Out-of-plane cell parts and ASE's cell tools.

The model reads a 3x3 cell as it reads positions, z ignored: the discs'
lattice is the xy projection ``cell[:2, :2]``, the third vector and the z
components of ``a1``, ``a2`` enter only through ``V = |det(cell)|`` and,
for ``yz`` and ``xz``, through the slope ``c`` of the plane of ``a1`` and
``a2`` (``s_bz = (c_x s_xb + c_y s_yb) / 2``; the derivation is in the notes
of ``GranularCalculator`` and in docs/theory.md).  Checked here against
ASE's own tools, which know nothing of the model:

- ``ase.calculators.fd.calculate_numerical_stress`` and
  ``FiniteDifferenceCalculator`` (all six stress components, every cell
  kind, hypothesis-drawn cells included);
- ``FrechetCellFilter``, ``UnitCellFilter`` and ``ExpCellFilter`` with an
  ASE optimiser, against the package's fixed-pressure FIRE;
- out-of-plane changes of the cell leave energy and forces to the bit and
  the list unbuilt, and change the stress as the formula says.

Filters are slow per step (scipy's ``expm``/``logm`` of 3x3 matrices,
three gradient evaluations a step), so the systems are small; and scipy's
OpenBLAS is held to one thread here (:func:`single_threaded_blas`).
"""
import ctypes
import warnings

import numpy as np
import pytest
from ase import Atoms
from ase.calculators.fd import FiniteDifferenceCalculator, calculate_numerical_stress
from ase.filters import ExpCellFilter, FrechetCellFilter, UnitCellFilter
from ase.optimize import BFGS
from helpers import PROPERTIES, all_properties, assert_matches, reference_of
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from ase_granular import GranularCalculator, random_packing
from ase_granular.calculator import ThicknessDriftWarning
from ase_granular.analysis import packing_fraction
from ase_granular.cell import plane_slope, thickness
from ase_granular.optimize import FIRE, fire_parameters

MASK = [1, 1, 0, 0, 0, 1]          # xx, yy, xy free: the cell stays in the plane
FILTERS = [FrechetCellFilter, UnitCellFilter, ExpCellFilter]
EPS = np.finfo(float).eps


@pytest.fixture(autouse=True, scope="module")
def single_threaded_blas():
    """numpy's and scipy's OpenBLAS at one thread while this module runs, as before after.

    The filters solve 9x9 systems (``expm_frechet``) a few times a step; on a
    loaded 2-core machine OpenBLAS's threads then wait for each other (this
    module: 205 s against 17 s single-threaded, at a load of 8).  Without
    those libraries (another BLAS, or no /proc) this does nothing.
    """
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "libscipy_openblas" in line}
    except OSError:
        paths = set()
    controls = []
    for path in sorted(paths):
        lib = ctypes.CDLL(path)
        for suffix in ("", "64_"):      # scipy's 32-bit, numpy's 64-bit interface
            get = getattr(lib, f"scipy_openblas_get_num_threads{suffix}", None)
            put = getattr(lib, f"scipy_openblas_set_num_threads{suffix}", None)
            if get is not None and put is not None:
                controls.append((put, get()))
                put(1)
    yield
    for put, before in controls:
        put(before)


def _new_filter(kind, atoms, **kwargs):
    if kind is ExpCellFilter:       # deprecated by ASE in favour of FrechetCellFilter
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return kind(atoms, **kwargs)
    return kind(atoms, **kwargs)


def assert_same(got, want, names=("energy", "energies", "forces")):
    """To the bit, except ``energy``: the calculator sums it in the kernel, or
    from the per-disc energies when those were asked for the previous
    configuration, a different order (an ulp or two apart)."""
    for name in names:
        if name == "energy":
            assert got[name] == pytest.approx(want[name], rel=8 * EPS, abs=0.0)
        else:
            assert np.array_equal(got[name], want[name]), name


def pressure_2d(atoms):
    """2D pressure (energy per area) from ASE's stress, for any accepted cell."""
    s = atoms.get_stress()
    return -0.5 * (s[0] + s[1]) * thickness(atoms.cell.array)


def with_out_of_plane_parts(atoms, a1z=0.0, a2z=0.0, a3=None):
    """A copy of ``atoms`` (own calculator) with z components on ``a1``, ``a2``
    and a third vector ``a3``, the discs lifted onto the plane of ``a1`` and
    ``a2`` (``z = p . c``, same xy): there ASE's strain derivative and the
    calculator's stress agree for any configuration."""
    out = atoms.copy()
    cell = out.cell.array.copy()
    cell[0, 2], cell[1, 2] = a1z, a2z
    if a3 is not None:
        cell[2] = a3
    out.set_cell(cell)              # Cartesian positions kept
    c = plane_slope(cell)
    positions = out.positions.copy()
    positions[:, 2] = 0.0 if c is None else positions[:, :2] @ c
    out.positions = positions
    out.calc = GranularCalculator(**atoms.calc.parameters)
    return out


# ------------------------------------------------------------------ cells as ASE leaves them
def test_rounding_level_out_of_plane_parts_are_accepted():
    """The cell of the report: ``BFGS(FrechetCellFilter(atoms))`` left
    ``cell[2, 0] = -5.4e-21`` and ``Lz = 1.0000000000048``; that is a cell
    like any other now, with the volume from the determinant."""
    atoms = random_packing(64, 0.9, seed=4)
    atoms.calc = GranularCalculator()
    flat = all_properties(atoms)
    cell = atoms.cell.array.copy()
    cell[2, 0], cell[2, 2] = -5.4e-21, 1.0000000000048
    atoms.set_cell(cell)
    got = all_properties(atoms)
    assert_same(got, flat)
    np.testing.assert_allclose(got["stress"] * 1.0000000000048, flat["stress"], rtol=4 * EPS,
                               atol=0.0)
    assert atoms.get_volume() == pytest.approx(abs(np.linalg.det(cell)), rel=4 * EPS)


@pytest.mark.filterwarnings("ignore:logm result may be inaccurate:RuntimeWarning")
@pytest.mark.parametrize("kind", FILTERS)
def test_filters_without_mask_run_to_zero_pressure(kind):
    """The report's reproduction: without a mask (and no ``scalar_pressure``)
    every filter now runs to convergence, where it must: zero pressure.

    The over-compressed packing expands until no pair overlaps (energy 0):
    then energy and stress are exactly 0, a flat landscape over a whole range
    of cells, so which cell (phi) is reached depends on the optimiser's path,
    as it does for the package's FIRE at ``pressure=0`` (checked too).  The
    out-of-plane parts of the cell stay at rounding level (BFGS's Hessian
    update couples the cell components, so Lz moves by ~1e-10).
    """
    atoms = random_packing(64, 0.9, seed=4)
    atoms.calc = GranularCalculator()
    phi0 = packing_fraction(atoms)
    assert atoms.get_potential_energy() > 0.0 and pressure_2d(atoms) > 0.1
    filt = _new_filter(kind, atoms)
    assert BFGS(filt, logfile=None, alpha=1.0).run(fmax=1e-8, steps=200)
    assert atoms.get_potential_energy() == 0.0
    np.testing.assert_array_equal(atoms.get_stress(), 0.0)
    assert packing_fraction(atoms) < phi0
    cell = atoms.cell.array
    assert np.abs(cell[:2, 2]).max() < 1e-12 * np.abs(cell[:2, :2]).max()
    np.testing.assert_allclose(cell[2], [0.0, 0.0, 1.0], rtol=0, atol=1e-9)

    ref = random_packing(64, 0.9, seed=4)
    ref.calc = GranularCalculator()
    fmax = 1e-8
    assert FIRE(ref, logfile=None, pressure=0.0, **fire_parameters(ref)).run(
        fmax=fmax, steps=100_000)
    area = abs(np.linalg.det(ref.cell.array[:2, :2]))
    assert pressure_2d(ref) == pytest.approx(0.0, abs=2 * fmax * len(ref) / area)


def test_scalar_pressure_without_mask_squeezes_lz():
    """Why ``scalar_pressure`` needs ``mask=[1, 1, 0, 0, 0, 1]``: nothing
    resists a squeeze along z (``s_zz = 0``: the energy does not depend on
    ``Lz``), so the filter's zz force is ``-p V`` at every step and ``Lz``
    shrinks while the in-plane cell relaxes (documented in the calculator)."""
    atoms = random_packing(32, 0.9, seed=2)
    atoms.calc = GranularCalculator()
    filt = UnitCellFilter(atoms, scalar_pressure=1e-2)
    lz = [atoms.cell.array[2, 2]]
    opt = BFGS(filt, logfile=None, alpha=1.0)
    with pytest.warns(ThicknessDriftWarning, match="mask"):      # and the calculator says so
        for _ in opt.irun(fmax=1e-8, steps=40):
            assert atoms.get_stress()[2] == 0.0
            lz.append(atoms.cell.array[2, 2])
    assert np.all(np.diff(lz[1:]) < 0.0) and lz[-1] < 0.95   # irun yields once before a step


def _thickness_warnings(run):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run()
    return [w for w in caught if issubclass(w.category, ThicknessDriftWarning)]


def test_a_filter_squeezing_lz_at_a_pressure_is_warned_once_naming_the_mask():
    """Without the mask at ``scalar_pressure`` the run drifts in Lz and never converges:
    the calculator sees the thickness change at every cell change and says so, once."""
    atoms = random_packing(32, 0.9, seed=2)
    atoms.calc = GranularCalculator()
    caught = _thickness_warnings(lambda: BFGS(UnitCellFilter(atoms, scalar_pressure=1e-2),
                                              logfile=None, alpha=1.0).run(fmax=1e-8, steps=30))
    assert len(caught) == 1, caught
    assert "mask=[1, 1, 0, 0, 0, 1]" in str(caught[0].message)

    masked = random_packing(32, 0.9, seed=2)
    masked.calc = GranularCalculator()
    assert not _thickness_warnings(lambda: BFGS(
        UnitCellFilter(masked, mask=[1, 1, 0, 0, 0, 1], scalar_pressure=1e-2),
        logfile=None, alpha=1.0).run(fmax=1e-8, steps=30))
    free = random_packing(32, 0.9, seed=2)          # zero pressure, no mask: Lz moves ~1e-10
    free.calc = GranularCalculator()
    assert not _thickness_warnings(lambda: BFGS(UnitCellFilter(free), logfile=None,
                                                alpha=1.0).run(fmax=1e-8, steps=30))

    def set_lz_once_then_shear():
        user = random_packing(32, 0.9, seed=2)
        user.calc = GranularCalculator()
        cell = user.cell.array.copy()
        cell[2, 2] = 3.0
        user.set_cell(cell)
        user.get_stress()
        for step in range(5):
            cell[1, 0] += 0.01 * cell[0, 0]
            user.set_cell(cell, scale_atoms=True)
            user.get_stress()
    assert not _thickness_warnings(set_lz_once_then_shear)


# ------------------------------------------------------------------ filters at fixed pressure
@pytest.fixture(scope="module")
def pressure_pair():
    """A packing pre-relaxed at 1.5 p by the package's FIRE (the common start),
    and the package's FIRE from there to p (the reference), Lz = 2."""
    p2, lz = 1e-2, 2.0
    start = random_packing(32, 0.9, seed=0, lz=lz)
    start.calc = GranularCalculator()
    FIRE(start, logfile=None, pressure=1.5 * p2, **fire_parameters(start)).run(
        fmax=1e-8, steps=100_000)
    ref = start.copy()
    ref.calc = GranularCalculator()
    assert FIRE(ref, logfile=None, pressure=p2, **fire_parameters(ref)).run(
        fmax=1e-10, steps=200_000)
    return p2, lz, start, ref


@pytest.mark.filterwarnings("ignore:logm result may be inaccurate:RuntimeWarning")
@pytest.mark.parametrize("kind", FILTERS)
def test_filters_with_mask_reach_the_packages_fixed_pressure_state(kind, pressure_pair):
    """``scalar_pressure`` with the in-plane mask: the same pressure, phi and
    energy as ``ase_granular.optimize.FIRE(pressure=p)`` from the same start.

    ``scalar_pressure`` is ASE's 3D pressure, energy per volume: a 2D pressure
    p (energy per area) is ``p / Lz``; with Lz = 2 a calculator dividing by
    the area instead of V would stop at twice the pressure.  The landscape has
    many minima; from this start every method falls into the same one
    (measured on seeds 0-3: 10 of 12 filter runs in the package's minimum to
    1e-10 in phi, ExpCellFilter twice in a neighbouring one, 1e-5 and 2e-3
    away).  Tolerances: at convergence the cell's generalised force is below
    fmax, so the 2D stress is within about ``2 fmax N / A`` of ``-p`` (x2
    for the finite-strain Jacobian).
    """
    p2, lz, start, ref = pressure_pair
    atoms = start.copy()
    atoms.calc = GranularCalculator()
    filt = _new_filter(kind, atoms, mask=MASK, scalar_pressure=p2 / lz)
    fmax = 1e-9
    assert BFGS(filt, logfile=None, alpha=1.0).run(fmax=fmax, steps=2000)
    area = abs(np.linalg.det(atoms.cell.array[:2, :2]))
    tol2d = 2 * fmax * len(atoms) / area
    assert pressure_2d(atoms) == pytest.approx(p2, abs=tol2d)
    assert pressure_2d(ref) == pytest.approx(p2, abs=1e-9)
    assert packing_fraction(atoms) == pytest.approx(packing_fraction(ref), abs=1e-8)
    assert atoms.get_potential_energy() == pytest.approx(ref.get_potential_energy(), rel=1e-6)
    s = atoms.get_stress()
    assert abs(s[5]) * lz < tol2d and abs(s[0] - s[1]) * lz < 2 * tol2d
    np.testing.assert_array_equal(s[2:5], 0.0)     # the masked cell stays in the plane
    np.testing.assert_array_equal(atoms.cell.array[2], [0.0, 0.0, lz])


# ------------------------------------------------------------------ ASE's finite differences
def _base(seed=3, n=32, phi=0.95, tilt=0.2, lz=1.0):
    atoms = random_packing(n, phi, tilt=tilt, seed=seed, lz=lz)
    atoms.calc = GranularCalculator()
    return atoms


CELL_KINDS = {
    "planar": {},
    "tilted a3": {"a3": [0.4, -0.3, 1.3]},
    "a1, a2 out of plane": {"a1z": 0.6, "a2z": -0.9},
    "all, Lz < 0": {"a1z": -0.3, "a2z": 0.8, "a3": [-0.5, 0.7, -1.7]},
}


def _fd_tolerance(atoms, eps, rel=1e-9, stress=None):
    """Central differences of the energy at strain ``eps``: the rounding of E,
    ``~ 8 eps_mach |E| / (eps V)``, plus the truncation, ``rel`` of the
    largest stress component (``O(eps**2)``; larger where a Hertzian contact,
    whose third derivative diverges at contact, opens or closes within the
    step).  ``stress``: the expected one (default the calculator's)."""
    stress = atoms.get_stress() if stress is None else stress
    return 8 * EPS * atoms.get_potential_energy() / (eps * atoms.get_volume()) + \
        rel * np.abs(stress).max()


@pytest.mark.parametrize("kind", CELL_KINDS)
def test_stress_matches_ase_numerical_stress(kind):
    """All six Voigt components against ``calculate_numerical_stress``, which
    strains the cell and the atoms by every ``I + eps`` (nine components).
    Discs in the plane of ``a1`` and ``a2``; yz and xz are non-zero when those
    leave the xy-plane."""
    atoms = with_out_of_plane_parts(_base(), **CELL_KINDS[kind])
    stress = atoms.get_stress()
    fd = calculate_numerical_stress(atoms, eps=1e-6)
    np.testing.assert_allclose(stress, fd, rtol=0, atol=_fd_tolerance(atoms, 1e-6))
    assert stress[2] == 0.0
    if kind in ("a1, a2 out of plane", "all, Lz < 0"):
        assert np.abs(stress[3:5]).min() > 1e-3 * np.abs(stress).max()
    else:
        np.testing.assert_array_equal(stress[3:5], 0.0)


@pytest.mark.parametrize("kind", ["planar", "all, Lz < 0"])
def test_finite_difference_calculator_agrees(kind):
    """ASE's ``FiniteDifferenceCalculator`` around ours: forces (all 3N
    components, z included) and stress."""
    atoms = with_out_of_plane_parts(_base(n=16, seed=5), **CELL_KINDS[kind])
    forces, stress = atoms.get_forces(), atoms.get_stress()
    fd = atoms.copy()
    fd.calc = FiniteDifferenceCalculator(GranularCalculator(), eps_disp=1e-6, eps_strain=1e-6)
    np.testing.assert_allclose(fd.get_forces(), forces, rtol=0,
                               atol=1e-8 * np.abs(forces).max())
    np.testing.assert_array_equal(fd.get_forces()[:, 2], 0.0)
    np.testing.assert_allclose(fd.get_stress(), stress, rtol=0,
                               atol=_fd_tolerance(atoms, 1e-6))
    assert fd.get_potential_energy() == atoms.get_potential_energy()


def test_the_height_term_is_the_only_difference_and_vanishes_at_force_balance():
    """ASE's strains carry each atom's z too: an atom at the height
    ``h = z - p . c`` above the plane of ``a1``, ``a2`` moves in-plane by
    ``h eps_zx``, which adds ``-sum h F / (2V)`` to ASE's (xz, yz).  The
    calculator leaves that term out (no property depends on z); here it is
    exactly the difference, and at force balance there is none."""
    atoms = with_out_of_plane_parts(_base(), **CELL_KINDS["all, Lz < 0"])
    positions = atoms.positions.copy()
    positions[:, 2] += np.random.default_rng(1).normal(scale=2.0, size=len(atoms))
    atoms.positions = positions
    c = plane_slope(atoms.cell.array)
    h = positions[:, 2] - positions[:, :2] @ c
    height_term = -(h @ atoms.get_forces()[:, :2]) / (2 * atoms.get_volume())   # (xz, yz)
    assert np.abs(height_term).min() > 1e-3 * np.abs(atoms.get_stress()).max()
    predicted = atoms.get_stress()
    predicted[4], predicted[3] = predicted[4] + height_term[0], predicted[3] + height_term[1]
    tol = _fd_tolerance(atoms, 1e-6, stress=predicted)
    np.testing.assert_allclose(calculate_numerical_stress(atoms, eps=1e-6), predicted,
                               rtol=0, atol=tol)

    FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=1e-12, steps=100_000)
    # heights kept (to the rounding of ASE's scaled round trip of the positions)
    np.testing.assert_allclose(atoms.positions[:, 2], positions[:, 2], rtol=0, atol=1e-14)
    np.testing.assert_allclose(calculate_numerical_stress(atoms, eps=1e-6), atoms.get_stress(),
                               rtol=0, atol=_fd_tolerance(atoms, 1e-6) + 1e-11)


# ------------------------------------------------------------------ out-of-plane changes
@pytest.mark.parametrize("change", [
    {"a3": [0.7, -0.4, 1.0]},                 # tilted third vector, same Lz: same V
    {"a3": [0.0, 0.0, 3.0]},                  # thicker: V x 3
    {"a1z": 0.5, "a2z": -0.25},               # a1, a2 out of the plane, a3 along z: same V
    {"a1z": 0.5, "a2z": -0.25, "a3": [1.0, 2.0, -1.5]},
])
def test_out_of_plane_changes(change):
    """On a cached calculator: energy, per-disc energies and forces to the bit,
    no list rebuild, and the stress as the formula says: xx, yy, xy through V
    only, zz 0, (yz, xz) from the slope; cached and fresh calculators agree to
    the bit (a slope must not force a rebuild, but must change V)."""
    atoms = _base(tilt=0.3)
    flat = all_properties(atoms)
    builds = atoms.calc.neighbour_list.builds
    v0 = atoms.get_volume()
    cell = atoms.cell.array.copy()
    cell[0, 2], cell[1, 2] = change.get("a1z", 0.0), change.get("a2z", 0.0)
    cell[2] = change.get("a3", cell[2])
    atoms.set_cell(cell)                      # same Cartesian positions (z = 0)
    got = all_properties(atoms)
    assert atoms.calc.neighbour_list.builds == builds
    assert_same(got, flat)
    v = atoms.get_volume()
    for name in ("stress", "stresses"):
        in_plane = got[name][..., [0, 1, 5]] * v / v0
        np.testing.assert_allclose(in_plane, flat[name][..., [0, 1, 5]], rtol=4 * EPS,
                                   atol=4 * EPS * np.abs(flat[name]).max())
        assert np.all(got[name][..., 2] == 0.0)
        c = plane_slope(cell)
        if c is None:
            assert np.all(got[name][..., 3:5] == 0.0)
        else:
            s = got[name]
            np.testing.assert_allclose(s[..., 3], 0.5 * (c[0] * s[..., 5] + c[1] * s[..., 1]),
                                       rtol=0, atol=0)
            np.testing.assert_allclose(s[..., 4], 0.5 * (c[0] * s[..., 0] + c[1] * s[..., 5]),
                                       rtol=0, atol=0)
    np.testing.assert_allclose(got["stresses"].sum(axis=0), got["stress"], rtol=0,
                               atol=1e-13 * np.abs(got["stress"]).max())
    fresh = atoms.copy()
    fresh.calc = GranularCalculator()
    assert_same(all_properties(fresh), got, names=PROPERTIES)
    # and back: the planar results again
    atoms.set_cell(_base(tilt=0.3).cell)
    assert_same(all_properties(atoms), flat, names=PROPERTIES)
    assert atoms.calc.neighbour_list.builds == builds


def test_in_plane_change_after_out_of_plane_change_is_seen():
    """An out-of-plane change takes the cheap path (the in-plane geometry is
    kept); an in-plane change after it must still be seen: brute force."""
    atoms = _base()
    atoms.get_forces()
    cell = atoms.cell.array.copy()
    cell[2] = [0.3, 0.1, 1.0]
    atoms.set_cell(cell)
    atoms.get_forces()
    cell[1, 0] += 1e-3
    atoms.set_cell(cell, scale_atoms=True)
    got = all_properties(atoms)
    ref = reference_of(atoms)
    assert_matches(got, ref, names=("energy", "energies", "forces"))
    for name in ("stress", "stresses"):     # the reference has the 3D volume too
        np.testing.assert_allclose(got[name][..., [0, 1, 5]], ref[name][..., [0, 1, 5]],
                                   rtol=0, atol=1e-12 * np.abs(ref[name]).max())


# ------------------------------------------------------------------ hypothesis
@st.composite
def general_cells(draw):
    """A rotated, tilted, stretched in-plane lattice of side L with random
    out-of-plane parts: a1z, a2z, a tilted a3 of either handedness."""
    L = 10.0 ** draw(st.floats(-2.0, 2.0))
    aspect = draw(st.floats(1.0, 3.0))
    tilt = draw(st.floats(-2.0, 2.0))
    theta = draw(st.floats(0.0, 2 * np.pi))
    rot = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
    cell = np.zeros((3, 3))
    cell[:2, :2] = np.array([[L, 0.0], [tilt * L, aspect * L]]) @ rot
    out_of_plane = st.one_of(st.just(0.0), st.floats(-2.0, 2.0))
    cell[0, 2], cell[1, 2] = draw(out_of_plane) * L, draw(out_of_plane) * L
    cell[2, :2] = [draw(out_of_plane) * L, draw(out_of_plane) * L]
    cell[2, 2] = draw(st.sampled_from([-1.0, 1.0])) * L * 10.0 ** draw(st.floats(-1.0, 1.0))
    # not (nearly) flat: a3 well out of the plane of a1 and a2
    assume(abs(np.linalg.det(cell)) > 1e-3 * np.prod(np.linalg.norm(cell, axis=1)))
    return cell


@settings(derandomize=True, deadline=None, database=None, max_examples=100,
          suppress_health_check=[HealthCheck.too_slow])
@given(cell=general_cells(), n=st.integers(1, 12), phi=st.floats(0.4, 1.3),
       seed=st.integers(0, 2 ** 31), alpha=st.sampled_from([2.0, 2.5]),
       heights=st.sampled_from([0.0, 0.0, 1.0]))
def test_general_cells_against_ase_and_the_planar_cell(cell, n, phi, seed, alpha, heights):
    """Random general cells: energy, energies and forces to the bit those of the
    planar cell with the same xy projection; stress xx, yy, xy the planar
    cell's rescaled by the volumes; all six components against ASE's
    finite-difference stress, for discs in the plane of a1, a2 or (heights)
    at random heights above it, with the height term added."""
    rng = np.random.default_rng(seed)
    H = cell[:2, :2]
    area = abs(np.linalg.det(H))
    shape = np.where(np.arange(n) < (n + 1) // 2, 1.0, 1.4)
    radii = shape * np.sqrt(phi * area / (np.pi * np.sum(shape ** 2)))
    xy = rng.random((n, 2)) @ H
    c = plane_slope(cell)
    h = heights * rng.normal(size=n) * np.linalg.norm(H, axis=1).min()
    positions = np.c_[xy, h if c is None else xy @ c + h]
    atoms = Atoms(numbers=[0] * n, positions=positions, cell=cell, pbc=(True, True, False))
    atoms.arrays["radius"] = radii
    atoms.calc = GranularCalculator(alpha=alpha)
    planar_cell = np.zeros((3, 3))
    planar_cell[:2, :2] = H
    planar_cell[2, 2] = 1.0
    planar = Atoms(numbers=[0] * n, positions=np.c_[xy, np.zeros(n)], cell=planar_cell,
                   pbc=(True, True, False))
    planar.arrays["radius"] = radii
    planar.calc = GranularCalculator(alpha=alpha)
    got, flat = all_properties(atoms), all_properties(planar)
    assert_same(got, flat)
    v = atoms.get_volume()
    scale = np.abs(flat["stress"]).max()
    # through V only (V here from numpy's det: a few ulps from the calculator's)
    np.testing.assert_allclose(got["stress"][[0, 1, 5]] * v, flat["stress"][[0, 1, 5]] * area,
                               rtol=1e-13, atol=1e-13 * scale * area)
    want = got["stress"].copy()
    height_term = -(h @ got["forces"][:, :2]) / (2 * v)       # 0 for discs in the plane
    want[4] += height_term[0]
    want[3] += height_term[1]
    fd = calculate_numerical_stress(atoms, eps=1e-6)
    np.testing.assert_allclose(fd, want, rtol=0,
                               atol=_fd_tolerance(atoms, 1e-6, rel=1e-7, stress=want))


# ------------------------------------------------------------------ FrechetCellFilter's logm warning
def _logm_warnings(atoms, steps):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        BFGS(FrechetCellFilter(atoms), logfile=None).run(fmax=1e-12, steps=steps)
    return sum("logm result may be inaccurate" in str(w.message) for w in caught)


def test_frechet_filters_logm_warning_is_ases_and_silenced_by_one_line():
    """FrechetCellFilter takes scipy's ``logm`` of ``N F`` (N the number of
    atoms, F the deformation gradient: ASE's ``get_positions_frechet``), and
    scipy warns when its estimate ``|expm(logm(A)) - A| / |A|`` exceeds 1000 eps.
    Near N = 64 (``log N`` about 4) that estimate is expm's own rounding:

    - EMT copper with 64 atoms warns just as the discs do, so the cause is not
      what the calculator returns;
    - the logarithm itself is accurate (to 1e-15 of one from the eigenvalues)
      while the warning fires;
    - the documented filter silences it and nothing else."""
    from ase.build import bulk
    from ase.calculators.emt import EMT
    copper = bulk("Cu", cubic=True).repeat((2, 2, 4))
    copper.rattle(0.05, seed=1)
    copper.set_cell(copper.cell * 1.02, scale_atoms=True)
    copper.calc = EMT()
    assert _logm_warnings(copper, 10) >= 5
    discs = random_packing(64, 0.9, seed=2)
    discs.calc = GranularCalculator()
    assert _logm_warnings(discs, 10) >= 5

    from scipy.linalg import logm
    rng = np.random.default_rng(0)
    for _ in range(5):
        F = np.eye(3)
        F[:2, :2] += 1e-4 * rng.normal(size=(2, 2))
        F = (F + F.T) / 2                     # symmetric: an exact log from eigh
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = logm(64 * F)
        assert any("logm result may be inaccurate" in str(w.message) for w in caught)
        w, V = np.linalg.eigh(64 * F)
        assert abs(got - (V * np.log(w)) @ V.T).max() < 1e-14

    discs = random_packing(64, 0.9, seed=2)
    discs.calc = GranularCalculator()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.filterwarnings("ignore", "logm result may be inaccurate", RuntimeWarning)
        BFGS(FrechetCellFilter(discs), logfile=None).run(fmax=1e-12, steps=10)
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]

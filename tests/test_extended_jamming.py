"""Jammed packings below the double-precision floor: ``jam(precision="double-double")`` and
the Newton refinement in double-double (``ase_granular.optimize.refine``)."""
import numpy as np
import pytest

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import contact_network, mean_diameter, pressure
from ase_granular.certificate import certify
from ase_granular.extended import drop_low_parts
from ase_granular.jamming import smallest_resolvable_pressure
from ase_granular.optimize.refine import STATUS, largest_force, refine


def _jammed(n=64, seed=4, p=1e-6):
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator()
    jam(atoms, p)
    return atoms


def test_refine_takes_a_double_minimum_to_the_double_double_floor():
    """From a packing jammed in double (forces ~1e-4 p d), two or three Newton iterations in
    double-double reach a force balance some ten orders below the double floor."""
    atoms = _jammed()
    p = pressure(atoms)
    d = mean_diameter(atoms)
    before = largest_force(atoms.get_forces())
    result = refine(atoms, 1e-14 * p * d)
    assert result.converged and result.message == "converged"
    assert result.iterations <= 4 and result.factorisations <= 4
    assert result.fmax < 1e-14 * p * d < 1e-6 * before
    assert largest_force(atoms.get_forces()) == result.fmax
    assert result.history[0] == pytest.approx(before, rel=1e-3)   # double-double vs double
    assert len(result.history) == result.iterations + 1
    lo = atoms.arrays["positions_lo"]
    assert np.all(np.abs(lo[:, :2]) <= 0.5 * np.spacing(np.abs(atoms.positions[:, :2])))
    assert abs(pressure(atoms) / p - 1.0) < 1e-3


def test_refine_refuses_bad_tolerances_and_reports_its_status():
    atoms = _jammed()
    for bad in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="fmax"):
            refine(atoms, bad)
    result = refine(atoms, 1e-300, max_iterations=2)
    assert result.status in (1, 2) and result.message in STATUS.values()
    assert not result.converged


@pytest.mark.parametrize("alpha", [2.0, 2.5])
def test_jam_below_the_double_floor(alpha):
    """A target four or more decades below the lowest pressure jam accepts in double:
    reached, with every force below 1e-10 p d (a force tolerance eleven orders below
    the double floor's), the contacts and overlaps decided in double-double."""
    atoms = random_packing(64, 0.84, seed=5)
    atoms.calc = GranularCalculator(alpha=alpha)
    floor = smallest_resolvable_pressure(atoms)
    target = 1e-12 if alpha == 2.0 else 1e-17
    assert target < 1e-3 * floor
    double = atoms.copy()
    double.calc = GranularCalculator(alpha=alpha)
    with pytest.raises(ValueError, match="raise the target"):
        jam(double, target)
    result = jam(atoms, target, precision="double-double", ftol=1e-10)
    d = mean_diameter(atoms)
    assert result["precision"] == "double-double"
    assert abs(pressure(atoms) / target - 1.0) <= 1e-2
    assert result["max_force"] < 1e-10 * target * d
    assert largest_force(atoms.get_forces()) == result["max_force"]
    assert result["certificate"] in ("jammed", "shear-unstable")
    certificate = certify(atoms, target)
    assert certificate.backbone.negative == 0 and certificate.backbone.zero == 0
    assert certificate.force_balance < 1e-7
    # p N^2 ~ 1e-9: the contact count is the fewest a stable packing of fixed shape has
    assert certificate.excess_contacts["fixed"] == 0
    network = contact_network(atoms)
    assert np.all(network.overlap > 0.0)
    # the overlaps are those of the contact law at this pressure, within a factor of 10
    typical = (target * d) ** (1.0 / (alpha - 1.0))
    assert 0.1 * typical < np.median(network.overlap) < 10.0 * typical


def test_jam_refuses_an_unknown_precision_or_cell_before_any_work():
    atoms = random_packing(16, 0.84, seed=1)
    atoms.calc = GranularCalculator()
    before = atoms.positions.copy()
    with pytest.raises(ValueError, match="precision"):
        jam(atoms, 1e-3, precision="quad")
    with pytest.raises(ValueError, match="precision"):
        jam(atoms, 1e-3, precision=2)
    with pytest.raises(ValueError, match="cell must be"):
        jam(atoms, 1e-3, precision="double-double", cell="loose")
    assert np.array_equal(atoms.positions, before) and "positions_lo" not in atoms.arrays


def _reference(atoms):
    """Forces and the in-plane virial of ``atoms`` at 50 digits (mpmath), over the pairs the
    calculator lists: each pair vector formed from the exact positions ``hi + lo``, the
    exact cell ``H + H_lo`` and the integer image recovered from the listed vector, the
    law applied exactly."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 50
    view = atoms.calc.pair_view(atoms)
    i_u, j_u = view.user_pairs()
    D = view.branch_vectors()
    hi = atoms.positions[:, :2]
    lo = atoms.arrays["positions_lo"][:, :2]
    H = atoms.cell.array[:2, :2]
    images = np.rint((D - (hi[j_u] - hi[i_u])) @ np.linalg.inv(H))
    X = [[mpmath.mpf(hi[q, c]) + mpmath.mpf(lo[q, c]) for c in range(2)] for q in range(len(hi))]
    H_lo = np.array(atoms.info.get("cell_lo", np.zeros((3, 3))), dtype=float)[:2, :2]
    Hm = [[mpmath.mpf(H[r, c]) + mpmath.mpf(H_lo[r, c]) for c in range(2)] for r in range(2)]
    radii = atoms.arrays["radius"]
    k = mpmath.mpf(atoms.calc.parameters["k"])
    alpha = mpmath.mpf(atoms.calc.parameters["alpha"])
    F = [[mpmath.mpf(0), mpmath.mpf(0)] for _ in range(len(hi))]
    W = [mpmath.mpf(0)] * 3
    largest = mpmath.mpf(0)
    for i, j, (a, b) in zip(i_u, j_u, images):
        vec = [X[j][c] - X[i][c] + int(a) * Hm[0][c] + int(b) * Hm[1][c] for c in range(2)]
        d = mpmath.sqrt(vec[0] ** 2 + vec[1] ** 2)
        delta = mpmath.mpf(radii[i]) + mpmath.mpf(radii[j]) - d
        if delta <= 0:
            continue
        fmag = k * delta ** (alpha - 1)
        f = [fmag * vec[0] / d, fmag * vec[1] / d]
        for c in range(2):
            F[j][c] += f[c]
            F[i][c] -= f[c]
        W[0] += vec[0] * f[0]
        W[1] += vec[1] * f[1]
        W[2] += vec[0] * f[1]
        largest = max(largest, fmag)
    return F, W, float(largest)


@pytest.mark.parametrize("p", [1e-10, 1e-12])
def test_jammed_packings_agree_with_a_50_digit_evaluation(p):
    """A packing jammed at p = 1e-10 and 1e-12 (N = 64): forces and stress within a few eps
    of the contact force scale of the 50-digit reference, where double's error is
    eps L / delta of it (some 1e-2 to 1e-4 here)."""
    atoms = random_packing(64, 0.84, seed=3)
    atoms.calc = GranularCalculator()
    jam(atoms, p, precision="double-double", ftol=1e-10)
    F, W, largest = _reference(atoms)
    ours = atoms.get_forces()
    eps = np.finfo(float).eps
    err = max(abs(float(ours[q, c] - F[q][c])) for q in range(len(atoms)) for c in range(2))
    assert err <= 4 * eps * largest, err / (eps * largest)
    volume = abs(np.linalg.det(atoms.cell.array))
    stress = atoms.get_stress()
    scale = max(abs(float(w)) for w in W) / volume
    for v, w in zip((0, 1, 5), W):
        assert abs(stress[v] + float(w) / volume) <= 8 * eps * scale
    # the double evaluation of the same packing is far off
    plain = atoms.copy()
    drop_low_parts(plain)
    plain.calc = GranularCalculator()
    plain_err = np.abs(plain.get_forces() - ours).max()
    assert plain_err > 1e3 * err


@pytest.mark.parametrize("optimizer, kwargs", [("Newton", {}), ("FIRE", {"pressure": 1e-6})])
def test_the_double_optimisers_refuse_low_parts(optimizer, kwargs):
    """Newton, and FIRE at fixed pressure, move the positions in double: with low parts
    present they refuse, naming the fix, and leave the Atoms as they were."""
    from ase_granular import optimize
    atoms = _jammed(n=32)
    atoms.arrays["positions_lo"] = np.zeros((len(atoms), 3))
    before = atoms.positions.copy()
    with pytest.raises(ValueError, match="positions_lo"):
        getattr(optimize, optimizer)(atoms, logfile=None, **kwargs).run(fmax=1e-12, steps=5)
    assert np.array_equal(atoms.positions, before)
    del atoms.arrays["positions_lo"]
    getattr(optimize, optimizer)(atoms, logfile=None, **kwargs).run(fmax=1e-3, steps=5)


def test_fire_in_double_double_takes_the_compiled_fire_steps():
    """At a pressure double resolves, FIRE with (zero) low parts takes the steps of the
    compiled FIRE in double: the two trajectories agree to rounding over 60 steps, and
    the low parts stay within half an ulp of the positions they belong to."""
    from ase_granular.optimize import FIRE, fire_parameters
    atoms = _jammed(p=1e-3)
    rng = np.random.default_rng(0)
    atoms.positions[:, :2] += rng.normal(scale=1e-3, size=(len(atoms), 2))
    plain = atoms.copy()
    plain.calc = GranularCalculator()
    extended = atoms.copy()
    extended.calc = GranularCalculator()
    extended.arrays["positions_lo"] = np.zeros((len(atoms), 3))
    for a in (plain, extended):
        FIRE(a, logfile=None, **fire_parameters(a)).run(fmax=1e-12, steps=60)
    total = extended.positions + extended.arrays["positions_lo"]
    assert np.abs(total - plain.positions).max() < 1e-12 * mean_diameter(atoms)
    assert not np.array_equal(extended.positions, atoms.positions)
    lo = extended.arrays["positions_lo"]
    assert np.all(np.abs(lo) <= 0.5 * np.spacing(np.abs(extended.positions)))
    assert np.any(lo != 0.0)


def test_fire_in_double_double_relaxes_what_newton_cannot():
    """Below the floor (p = 1e-12) a disturbance of 100 overlaps breaks contacts: Newton's
    refinement stops at once (no backbone matrix it can trust), FIRE in double-double
    relaxes the discs into a basin, and the refinement then finishes the force balance."""
    from ase_granular.extended import add_displacement
    from ase_granular.optimize import relax
    atoms = _jammed(n=64)
    jam(atoms, 1e-12, precision="double-double", ftol=1e-10)
    p, d = pressure(atoms), mean_diameter(atoms)
    add_displacement(atoms, np.random.default_rng(0).normal(scale=1e-10 * d,
                                                             size=(len(atoms), 2)))
    newton = atoms.copy()
    newton.calc = GranularCalculator()
    assert not refine(newton, 1e-10 * p * d).converged
    steps = relax(atoms, 1e-3 * p * d)
    assert 0 < steps < 20_000
    assert "positions_lo" in atoms.arrays
    assert largest_force(atoms.get_forces()) < 1e-3 * p * d
    assert refine(atoms, 1e-10 * p * d).converged
    assert abs(pressure(atoms) / p - 1.0) < 1e-3


def test_a_continuation_step_that_rearranges_below_the_floor_goes_through_fire(monkeypatch):
    """The continuation's fallback below the floor: its first step is made to land far
    from its prediction (100 overlaps off), where Newton fails; FIRE in double-double then
    relaxes it and the refinement converges, with the low parts kept throughout."""
    import ase_granular.deep as deep
    from ase_granular.extended import add_displacement
    atoms = _jammed(n=64)
    jam(atoms, 1e-11, precision="double-double", ftol=1e-10)
    d = mean_diameter(atoms)
    calls = []

    def disturbed(a, fmax, **kwargs):
        calls.append(fmax)
        if len(calls) == 2:      # the first continuation step's refinement (1 refines in place)
            add_displacement(a, np.random.default_rng(1).normal(scale=1e-10 * d,
                                                                 size=(len(a), 2)))
        return refine(a, fmax, **kwargs)

    monkeypatch.setattr(deep, "refine", disturbed)
    result = jam(atoms, 5e-12, precision="double-double", ftol=1e-10)
    assert result["fire_runs"] == 1
    assert result["max_force"] < 1e-10 * 5e-12 * d
    assert "positions_lo" in atoms.arrays


def test_jam_in_double_drops_low_parts_and_double_double_continues_from_them():
    atoms = _jammed(n=32)
    atoms.arrays["positions_lo"] = np.zeros((len(atoms), 3))
    jam(atoms, 1e-4)
    assert "positions_lo" not in atoms.arrays
    first = jam(atoms, 1e-11, precision="double-double", ftol=1e-10)
    assert first["start_pressure"] > 1e-11
    again = jam(atoms, 5e-12, precision="double-double", ftol=1e-10)
    assert again["start_pressure"] == pytest.approx(1e-11, rel=2e-2)   # where it stood
    assert again["max_force"] < 1e-10 * 5e-12 * mean_diameter(atoms)


# ------------------------------------------------------------------ the cell free
def _cell_residual(atoms, p):
    """``max |s + p I|`` (2D stress, energy per area) and the free-cell tolerance scale
    ``sqrt(N) / A`` (the cell force of FIRE at fixed pressure, per unit fmax)."""
    from ase_granular.cell import thickness
    s = atoms.get_stress(voigt=True)[[0, 1, 5]] * thickness(atoms.cell.array)
    area = abs(np.linalg.det(atoms.cell.array[:2, :2]))
    return float(np.abs(s + np.array([p, p, 0.0])).max()), np.sqrt(len(atoms)) / area


def test_refine_with_the_cell_free_reaches_the_stress_of_the_pressure():
    """refine(pressure=p): discs and cell (both parts) relaxed until the stress is -p I to
    within fmax sqrt(N) / A, below what a cell in double resolves (B eps, some 1e-17 here,
    against a tolerance of 5e-18); the certificate, cell free, says jammed."""
    atoms = random_packing(64, 0.84, seed=2)
    atoms.calc = GranularCalculator()
    jam(atoms, 1e-6, cell="free")
    d = mean_diameter(atoms)
    fmax = 1e-10 * 5e-7 * d
    result = refine(atoms, fmax, pressure=5e-7)
    assert result.converged and result.cell_steps >= 1
    assert result.cell_force < fmax and result.fmax < fmax
    residual, scale = _cell_residual(atoms, 5e-7)
    assert residual < fmax * scale
    assert np.any(atoms.info["cell_lo"][:2, :2] != 0.0)
    rounded = atoms.copy()                  # the cell in double: its low parts dropped
    del rounded.info["cell_lo"]
    rounded.calc = GranularCalculator()
    assert _cell_residual(rounded, 5e-7)[0] > 10 * fmax * scale
    assert certify(atoms, 5e-7).verdict == "jammed"
    with pytest.raises(ValueError, match="pressure"):
        refine(atoms, fmax, pressure=-1.0)


def test_jam_in_double_double_with_the_cell_free_is_jammed_at_1e_12(tmp_path):
    """jam(precision="double-double", cell="free") at p = 1e-12: shear-stabilised (the
    certificate, cell free: jammed), the force balance and the stress at their
    tolerances, and written and read back exactly, both parts of discs and cell."""
    from ase_granular.io import read_packing, write_packing
    atoms = random_packing(64, 0.84, seed=1)
    atoms.calc = GranularCalculator()
    p = 1e-12
    result = jam(atoms, p, precision="double-double", ftol=1e-10, cell="free")
    d = mean_diameter(atoms)
    assert result["certificate"] == "jammed" and result["cell"] == "free"
    assert result["max_force"] < 1e-10 * p * d
    residual, scale = _cell_residual(atoms, p)
    assert residual < 1e-10 * p * d * scale
    certificate = certify(atoms, p)
    assert certificate.excess_contacts["free"] >= 0
    assert not certificate.backbone.negative and not certificate.inertia.negative
    write_packing(tmp_path / "p.extxyz", atoms)
    back = read_packing(tmp_path / "p.extxyz")
    assert np.array_equal(back.arrays["positions_lo"], atoms.arrays["positions_lo"])
    assert np.array_equal(back.info["cell_lo"], atoms.info["cell_lo"])
    back.calc = GranularCalculator()
    fresh = atoms.copy()           # a list of the same history: the same order of the sums
    fresh.calc = GranularCalculator()
    assert np.array_equal(back.get_forces(), fresh.get_forces())
    # the cell in double (its low parts dropped) is no longer at the pressure
    rounded = atoms.copy()
    del rounded.info["cell_lo"]
    rounded.calc = GranularCalculator()
    assert _cell_residual(rounded, p)[0] > 10 * residual


def test_shear_refuses_a_packing_in_double_double():
    """Shear moves discs and cell in double: with low parts it refuses, naming the fix, and
    the Atoms is unchanged; after drop_low_parts it runs."""
    from ase_granular import quasistatic_shear
    atoms = _jammed(n=32)
    atoms.arrays["positions_lo"] = np.zeros((len(atoms), 3))
    before = atoms.positions.copy()
    with pytest.raises(ValueError, match="drop_low_parts"):
        quasistatic_shear(atoms, 1e-3, 1e-3, progress=False)
    assert np.array_equal(atoms.positions, before) and "positions_lo" in atoms.arrays
    drop_low_parts(atoms)
    assert len(quasistatic_shear(atoms, 1e-3, 1e-3, progress=False)) == 2

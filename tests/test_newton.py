"""Newton on the exact Hessian (ase_granular.optimize.newton): the force floor, FIRE's minima, the
fallback, the rattlers, the ASE protocol, the linear-response shear predictor."""
import numpy as np
import pytest
from ase.constraints import FixAtoms
from ase.io import Trajectory

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import contact_network, rattler_mask
from ase_granular.analysis import rattlers as rattlers_of_network
from ase_granular.linalg import STATUS, cg
from ase_granular.backbone import energy_change, rattlers
from ase_granular.elasticity import force_balance
from ase_granular.optimize import Newton
from ase_granular.optimize import FIRE, fire_parameters
from ase_granular.cell import apply_shear
from ase_granular.shear import stable_pairs

from reference import ldl_matrix

FLOOR = 1e-12


def largest_force(atoms):
    forces = atoms.get_forces()
    return float(np.sqrt(np.einsum("ij,ij->i", forces, forces).max()))


def largest_backbone_force(atoms):
    """max |F_i| of the contacts between non-rattlers, what Newton's step acts on (the
    rattlers are relaxed apart, and the backbone can push into them on the way)."""
    return force_balance(contact_network(atoms), ~rattler_mask(atoms)).residual


def fire_relax(atoms, fmax, steps=1_000_000):
    assert FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=fmax, steps=steps)


def with_calc(atoms, alpha):
    atoms = atoms.copy()
    atoms.calc = GranularCalculator(alpha=alpha)
    return atoms


def backbone_pairs(atoms):
    return stable_pairs(contact_network(atoms))


@pytest.fixture(scope="module", params=[2.0, 2.5], ids=["harmonic", "hertzian"])
def jammed(request):
    """A jammed packing at p = 1e-3 relaxed to the force floor, and alpha."""
    alpha = request.param
    atoms = random_packing(128, 0.84, seed=11)
    atoms.calc = GranularCalculator(alpha=alpha)
    jam(atoms, 1e-3)
    fire_relax(atoms, FLOOR)
    return atoms, alpha


@pytest.fixture(scope="module", params=[2.0, 2.5], ids=["harmonic", "hertzian"])
def prerelaxed(request):
    """A random packing at phi = 0.88 relaxed by FIRE to fmax 1e-4."""
    alpha = request.param
    atoms = random_packing(200, 0.88, seed=5)
    atoms.calc = GranularCalculator(alpha=alpha)
    fire_relax(atoms, 1e-4)
    return atoms, alpha


# ------------------------------------------------------------------ the force floor
def test_reaches_the_floor_from_a_fire_prerelaxed_start(prerelaxed):
    start, alpha = prerelaxed
    atoms = with_calc(start, alpha)
    opt = Newton(atoms, logfile=None)
    assert opt.run(fmax=FLOOR, steps=200)
    assert largest_force(atoms) < FLOOR
    assert opt.n_newton_steps >= 1 and opt.n_factorisations >= 1
    assert opt.n_hessian_calls >= opt.n_newton_steps


def test_reaches_the_floor_after_a_strain_increment(jammed):
    start, alpha = jammed
    for strain in (1e-4, 1e-3):
        atoms = with_calc(start, alpha)
        apply_shear(atoms, strain, start.cell.array)
        assert largest_force(atoms) > 1e-7
        opt = Newton(atoms, logfile=None)
        assert opt.run(fmax=FLOOR, steps=300)
        assert largest_force(atoms) < FLOOR


def test_quadratic_convergence_on_a_stable_packing(jammed):
    """From a slightly perturbed minimum: Newton steps square the residual, to the floor in a
    few iterations."""
    start, alpha = jammed
    atoms = with_calc(start, alpha)
    keep = ~rattler_mask(atoms)
    rng = np.random.default_rng(3)
    atoms.positions[keep, :2] += rng.normal(scale=1e-5, size=(int(keep.sum()), 2))
    opt = Newton(atoms, logfile=None, newton_from=None)
    history = []        # what each step did, and the backbone's largest force after it
    opt.attach(lambda: history.append((opt.last_method if opt.nsteps else None,
                                       largest_backbone_force(atoms))))
    assert opt.run(fmax=FLOOR, steps=20)
    assert largest_force(atoms) < FLOOR
    assert history[0][1] > 1e-6 and history[-1][1] < FLOOR
    assert opt.n_fallbacks == 0 and opt.n_newton_steps <= 4
    steps = [(a[1], b[1]) for a, b in zip(history[:-1], history[1:]) if b[0] == "newton"]
    # each Newton step: f_next <= f^2 / f_c, f_c a small fraction of the median contact
    # force (~1e-3 here), down to the floor of the forces (~1e-14 here, not quadratic)
    median = float(np.median(contact_network(atoms).force))
    for before, after in steps:
        assert after <= max(before ** 2 / (1e-2 * median), 100 * FLOOR)
    # and the first one already gains far more than a linear method's step would
    assert steps[0][1] < 1e-2 * steps[0][0]


# ------------------------------------------------------------------ FIRE's minimum
def test_same_minimum_as_fire_in_the_same_basin(jammed):
    start, alpha = jammed
    results = []
    for method in ("newton", "fire"):
        atoms = with_calc(start, alpha)
        apply_shear(atoms, 2e-5, start.cell.array)
        if method == "newton":
            assert Newton(atoms, logfile=None).run(fmax=FLOOR, steps=300)
        else:
            fire_relax(atoms, FLOOR)
        results.append(atoms)
    a, b = results
    ea, eb = a.get_potential_energy(), b.get_potential_energy()
    assert abs(ea - eb) <= 1e-12 * abs(eb)
    assert backbone_pairs(a) == backbone_pairs(b)
    keep = ~rattler_mask(b)
    assert np.array_equal(keep, ~rattler_mask(a))
    shift = a.positions[keep, :2] - b.positions[keep, :2]
    shift -= shift.mean(axis=0)                # Newton pins a disc, FIRE keeps the centre
    assert np.abs(shift).max() < 1e-8
    assert largest_force(a) < FLOOR and largest_force(b) < FLOOR


# ------------------------------------------------------------------ the fallback
@pytest.mark.parametrize("alpha", [2.0, 2.5])
def test_falls_back_and_converges_from_a_random_start(alpha):
    atoms = random_packing(160, 0.9, seed=2)
    atoms.calc = GranularCalculator(alpha=alpha)
    opt = Newton(atoms, logfile=None)
    assert opt.run(fmax=FLOOR, steps=500)
    assert largest_force(atoms) < FLOOR
    assert opt.n_fallbacks >= 1 and opt.n_fallback_steps > 0
    assert opt.n_force_calls > opt.n_fallback_steps


def test_falls_back_when_the_hessian_is_indefinite():
    """Newton from the start (no FIRE first) at a random, overlapping state, shifts not
    allowed: the first factorisation has negative pivots, so FIRE takes over, and the run
    still ends at the floor."""
    atoms = random_packing(128, 0.9, seed=4)
    atoms.calc = GranularCalculator()
    opt = Newton(atoms, logfile=None, newton_from=None, max_shifted_steps=0)
    opt.fmax = FLOOR
    opt.step()
    assert opt.last_method == "fire" and opt.n_factorisations == 1
    assert opt.failures == {"indefinite": 1}
    assert opt.run(fmax=FLOOR, steps=500)
    assert largest_force(atoms) < FLOOR


def test_shifts_an_indefinite_hessian_until_it_is_positive_definite():
    """The same start with shifts allowed: within a few steps one solves with the
    smallest shifted matrix that is positive definite (checked against its eigenvalues)
    and lowers the energy; the run ends at the floor."""
    atoms = random_packing(128, 0.9, seed=4)
    atoms.calc = GranularCalculator()
    opt = Newton(atoms, logfile=None, newton_from=None, max_shifted_steps=8)
    opt.fmax = FLOOR
    for _ in range(5):
        e0 = atoms.get_potential_energy()
        H = atoms.calc.get_hessian(atoms).toarray()
        rattler = rattlers(atoms.calc.pair_view(atoms))   # of the Hessian's state
        opt.step()
        if opt.last_method == "newton" and opt.solver.factor.shift > 0.0:
            break
    else:
        pytest.fail("no shifted Newton step in five steps")
    shift = opt.solver.factor.shift
    assert opt.min_shift <= shift <= opt.max_shift
    assert atoms.get_potential_energy() < e0
    # the factor is of the backbone matrix shifted by s m: rebuilt from L D L^T, its
    # backbone off-diagonal blocks are the Hessian's, it is positive definite, and
    # shifted back by 0.9 s m (a tenth of the shift left) it is not
    M = ldl_matrix(opt.solver.factor.arrays)
    size = len(M)
    keep = np.repeat(~rattler, 2)
    disc = np.arange(size) // 2
    off = (disc[:, None] != disc[None, :]) & np.outer(keep, keep)
    assert np.allclose(M[off], H[off], rtol=0, atol=1e-12)
    typical = np.median(np.diag(M)[keep])
    assert np.linalg.eigvalsh(M).min() > 0.0
    if shift > opt.min_shift:
        assert np.linalg.eigvalsh(M - 0.9 * shift * typical * np.eye(size)).min() < 0.0
    assert opt.run(fmax=FLOOR, steps=500)
    assert largest_force(atoms) < FLOOR


# ------------------------------------------------------------------ the ASE protocol
def test_refuses_constraints_and_other_calculators(jammed):
    start, alpha = jammed
    atoms = with_calc(start, alpha)
    atoms.set_constraint(FixAtoms([0]))
    with pytest.raises(ValueError, match="constraints"):
        Newton(atoms, logfile=None)
    atoms.set_constraint()
    opt = Newton(atoms, logfile=None)
    atoms.set_constraint(FixAtoms([0]))
    with pytest.raises(ValueError, match="constraints"):
        opt.run(fmax=1e-6)
    with pytest.raises(ValueError, match="constraints"):
        opt.step()
    from ase.calculators.emt import EMT
    other = start.copy()
    other.calc = EMT()
    with pytest.raises(TypeError, match="GranularCalculator"):
        Newton(other, logfile=None)
    with pytest.raises(ValueError, match="restart"):
        Newton(with_calc(start, alpha), restart="x.json", logfile=None)


def test_logfile_trajectory_observers_and_counters(jammed, tmp_path):
    start, alpha = jammed
    atoms = with_calc(start, alpha)
    apply_shear(atoms, 1e-4, start.cell.array)
    log, traj = tmp_path / "newton.log", tmp_path / "newton.traj"
    seen = []
    with Newton(atoms, logfile=str(log), trajectory=str(traj)) as opt:
        opt.attach(lambda: seen.append(opt.nsteps))
        assert opt.run(fmax=FLOOR, steps=300)
    lines = log.read_text().splitlines()
    assert lines[0].split()[:3] == ["Step", "Energy", "fmax"]
    assert len(lines) == opt.nsteps + 2
    assert float(lines[-1].split()[3]) < FLOOR
    assert {line.split()[-1] for line in lines[2:]} <= {"newton", "rattlers", "fire"}
    with Trajectory(str(traj)) as frames:
        assert len(frames) == opt.nsteps + 1
        assert np.allclose(frames[-1].positions, atoms.positions, rtol=0, atol=1e-14)
    assert seen == list(range(opt.nsteps + 1))
    for name in ("n_force_calls", "n_hessian_calls", "n_factorisations", "n_solves",
                 "n_cg_iterations", "n_fallback_steps", "n_fallbacks", "n_newton_steps"):
        assert isinstance(getattr(opt, name), int)
    assert opt.n_force_calls >= opt.nsteps and opt.n_solves >= opt.n_newton_steps


def test_converged_start_takes_no_step(jammed):
    start, alpha = jammed
    atoms = with_calc(start, alpha)
    opt = Newton(atoms, logfile=None)
    assert opt.run(fmax=1e-10, steps=10)
    assert opt.nsteps == 0 and opt.n_hessian_calls == 0


# ------------------------------------------------------------------ pieces
def test_rattlers_of_the_pair_view_are_the_contact_network_s(jammed):
    start, alpha = jammed
    atoms = with_calc(start, alpha)
    apply_shear(atoms, 1e-3, start.cell.array)
    assert np.array_equal(rattlers(atoms.calc.pair_view(atoms)),
                          rattlers_of_network(contact_network(atoms)))


def test_pairwise_energy_change(jammed):
    """The pairwise change equals the plain difference where that is accurate, and stays
    accurate (linear in the step) where the plain difference is rounding."""
    start, alpha = jammed
    atoms = with_calc(start, alpha)
    apply_shear(atoms, 1e-3, start.cell.array)
    calc = atoms.calc
    pairs = calc.pair_view(atoms)
    D = pairs.branch_vectors()
    keep = np.ones(len(atoms), dtype=bool)
    forces = atoms.get_forces()[:, :2]
    direction = forces / np.abs(forces).max()
    u_n = np.ascontiguousarray(direction[pairs.order_n])
    e0 = atoms.get_potential_energy()
    args = (D, pairs.i_p, pairs.j_p, pairs.radius_n, keep, u_n)
    t = 1e-4
    moved = atoms.copy()
    moved.calc = GranularCalculator(alpha=alpha)
    moved.positions[:, :2] += t * direction
    plain = moved.get_potential_energy() - e0
    pairwise = energy_change(*args, t, pairs.k, pairs.alpha)
    assert pairwise == pytest.approx(plain, rel=1e-7)
    slope = -float(np.sum(forces * direction))
    tiny = 1e-13
    assert energy_change(*args, tiny, pairs.k, pairs.alpha) == pytest.approx(tiny * slope,
                                                                             rel=1e-6)


def test_truncated_cg_stops_at_negative_curvature():
    A = np.diag([2.0, 1.0, -1.0])
    b = np.array([1.0, 1.0, 1.0])
    x, code, iterations = cg(A, b, rtol=0.0, atol=1e-12, maxiter=10, M=lambda r: r.copy())
    status = STATUS[code]
    assert status == "curvature" and float(x @ b) > 0.0
    x, code, _ = cg(np.diag([2.0, 1.0, 4.0]), b, rtol=0.0, atol=1e-12, maxiter=10,
                    M=lambda r: r.copy())
    status = STATUS[code]
    assert status == "converged" and np.allclose(x, [0.5, 1.0, 0.25])


# ------------------------------------------------------------------ the shear predictor
def test_shear_predictor_lands_in_fires_minimum(jammed):
    """An elastic increment: affine + linear response, then Newton, ends where FIRE does
    (same energy to 1e-12), in a few force evaluations."""
    start, alpha = jammed
    reference = start.cell.array.copy()
    a = with_calc(start, alpha)
    opt = Newton(a, logfile=None)
    u = opt.shear_predictor(2e-5, reference)
    assert u is not None and np.abs(u).max() > 0
    assert np.allclose(a.cell.array[1, 0], reference[1, 0] + 2e-5 * reference[1, 1],
                       rtol=0, atol=1e-15)
    calls = opt.n_force_calls
    assert opt.run(fmax=FLOOR, steps=100)
    assert opt.n_fallbacks == 0 and opt.n_force_calls - calls < 40
    b = with_calc(start, alpha)
    apply_shear(b, 2e-5, reference)
    fire_relax(b, FLOOR)
    assert abs(a.get_potential_energy() - b.get_potential_energy()) <= \
        1e-12 * b.get_potential_energy()
    assert backbone_pairs(a) == backbone_pairs(b)


# ------------------------------------------------------------------ fixed pressure
@pytest.mark.parametrize("mask", [(True, True, True), (True, True, False)])
def test_fixed_pressure_reaches_fire_s_state(jammed, mask):
    """From a fixed-pressure minimum of the package FIRE, slightly perturbed (discs and
    cell), Newton at fixed pressure and FIRE at fixed pressure come back to the same state:
    the same pressure, phi, energy and contacts, with the cell converged as FIRE defines
    it."""
    start, alpha = jammed
    p = 1e-3
    base = with_calc(start, alpha)
    assert FIRE(base, logfile=None, pressure=p, cell_mask=mask,
                **fire_parameters(base)).run(fmax=FLOOR, steps=10**6)
    rng = np.random.default_rng(3)
    base.positions[:, :2] += rng.normal(scale=1e-7, size=(len(base), 2))
    cell = base.cell.array.copy()
    cell[:2, :2] *= 1.0 + 1e-6
    cell[1, 0] += 1e-6 * cell[1, 1]
    base.set_cell(cell, scale_atoms=True)
    results = []
    for method in ("newton", "fire"):
        atoms = with_calc(base, alpha)
        if method == "newton":
            opt = Newton(atoms, logfile=None, pressure=p, cell_mask=mask)
            assert opt.run(fmax=FLOOR, steps=300)
            assert opt.n_cell_steps >= 1
            g, worst = opt._cell_residual()
            assert worst < FLOOR
        else:
            assert FIRE(atoms, logfile=None, pressure=p, cell_mask=mask,
                        **fire_parameters(atoms)).run(fmax=FLOOR, steps=10**6)
        results.append(atoms)
    a, b = results
    area = [abs(np.linalg.det(x.cell.array[:2, :2])) for x in results]
    stress = [x.get_stress() * x.cell.array[2, 2] for x in results]
    tolerance = FLOOR * len(a) / min(area)          # FIRE's cell test, per area
    for s in stress:
        assert abs(-0.5 * (s[0] + s[1]) - p) < tolerance
        if mask[2]:
            assert abs(s[5]) < tolerance
    assert abs(area[0] / area[1] - 1.0) < 1e-8
    assert abs(a.get_potential_energy() / b.get_potential_energy() - 1.0) < 1e-8
    assert backbone_pairs(a) == backbone_pairs(b)
    if not mask[2]:                                 # the tilt follows e_xx alone
        for x in results:
            ratio = x.cell.array[1, 0] / x.cell.array[0, 0]
            assert abs(ratio / (base.cell.array[1, 0] / base.cell.array[0, 0]) - 1) < 1e-12


def test_fixed_pressure_refuses_bad_parameters(jammed):
    start, alpha = jammed
    atoms = with_calc(start, alpha)
    with pytest.raises(ValueError, match="pressure must be finite"):
        Newton(atoms, logfile=None, pressure=float("nan"))
    with pytest.raises(ValueError, match="three flags"):
        Newton(atoms, logfile=None, pressure=1e-3, cell_mask=(True, True))
    with pytest.raises(ValueError, match="cell_factor"):
        Newton(atoms, logfile=None, pressure=1e-3, cell_factor=0.0)


# ------------------------------------------------------------------ quasistatic shear
def test_quasistatic_shear_with_newton_follows_fire_s_curve(jammed):
    """quasistatic_shear(optimizer=Newton) (one optimiser, the predictor each step) gives
    FIRE's stress-strain curve to 1e-10 up to the first stress drop, and its records
    name the method and count the evaluations and solves."""
    from ase_granular import quasistatic_shear
    start, alpha = jammed
    curves = {}
    for name, optimizer in (("newton", Newton), ("fire", None)):
        atoms = with_calc(start, alpha)
        curves[name] = quasistatic_shear(atoms, 0.004, 2e-4, fmax=FLOOR,
                                         optimizer=optimizer, progress=False)
    tau = {k: np.array([r["shear_stress"] for r in v]) for k, v in curves.items()}
    drops = np.flatnonzero(np.diff(tau["fire"]) < 0)
    end = drops[0] + 1 if len(drops) else len(tau["fire"])
    assert end >= 3
    assert np.abs(tau["newton"][:end] - tau["fire"][:end]).max() < 1e-10
    for record in curves["newton"]:
        assert record["method"] in ("newton", "newton+fire")
        assert record["force_evaluations"] >= 1 and record["solves"] >= 0
    assert all(r["method"] == "fire" and r["solves"] == 0 for r in curves["fire"])
    assert sum(r["force_evaluations"] for r in curves["newton"]) < \
        sum(r["force_evaluations"] for r in curves["fire"])


def test_steps_across_the_first_contact_change_as_fire_does():
    """Bracket the first change of the contact set of a small packing under AQS
    (first_contact_change), then cross it in one increment from the relaxed state just
    before it: Newton with the predictor reaches the floor, in FIRE's minimum (same
    energy, same contacts), with the contact set changed."""
    from ase_granular import first_contact_change
    atoms = random_packing(48, 0.84, seed=21)
    atoms.calc = GranularCalculator()
    jam(atoms, 1e-3)
    fire_relax(atoms, FLOOR)
    reference = atoms.cell.array.copy()
    probe = with_calc(atoms, 2.0)
    change = first_contact_change(probe, 1e-3, 0.2, tolerance=1e-7, fmax=FLOOR)
    assert change is not None
    before = with_calc(atoms, 2.0)
    apply_shear(before, change["strain_before"], reference)
    fire_relax(before, FLOOR)
    contacts_before = backbone_pairs(before)
    across = change["strain_after"] + 0.5 * (change["strain_after"] - change["strain_before"])
    results = []
    for method in ("newton", "fire"):
        state = with_calc(before, 2.0)
        if method == "newton":
            opt = Newton(state, logfile=None)
            opt.shear_predictor(across, reference)
            assert opt.run(fmax=FLOOR, steps=500)
        else:
            apply_shear(state, across, reference)
            fire_relax(state, FLOOR)
        results.append(state)
    a, b = results
    assert largest_force(a) < FLOOR
    assert backbone_pairs(a) == backbone_pairs(b) != contacts_before
    assert abs(a.get_potential_energy() / b.get_potential_energy() - 1.0) < 1e-10


# ------------------------------------------------------------------ many starts at fixed pressure
def pressure_of(atoms):
    s = atoms.get_stress() * atoms.cell.array[2, 2]
    return -0.5 * (s[0] + s[1])


def enthalpy(atoms, p):
    return atoms.get_potential_energy() + p * abs(np.linalg.det(atoms.cell.array[:2, :2]))


def assert_true_minimum(atoms, fmax):
    """Every force below fmax, and the backbone's pinned Newton matrix (the exact Hessian of
    the backbone's contacts, one disc pinned: the two translations taken out, the rattlers'
    rows decoupled) positive definite: a minimum, not a saddle."""
    from ase_granular.backbone import backbone_system
    assert largest_force(atoms) < fmax
    H = atoms.calc.get_hessian(atoms).tocsr().copy()
    pin, _ = backbone_system(H, rattlers(atoms.calc.pair_view(atoms)))
    assert pin >= 0
    eigenvalues = np.linalg.eigvalsh(H.toarray())
    assert eigenvalues.min() > -1e-9 * eigenvalues.max(), eigenvalues[:4]


def pressure_start(kind, seed, p):
    atoms = random_packing(64, 0.86, seed=seed)
    atoms.calc = GranularCalculator()
    if kind == "jammed":              # jammed at p = 1e-2, then taken to p
        jam(atoms, 1e-2)
    return atoms


@pytest.mark.parametrize("kind, seed, p", [
    ("random", 0, 1e-4), ("random", 1, 1e-4), ("random", 2, 1e-4), ("random", 1, 1e-5),
    ("jammed", 0, 1e-3), ("jammed", 0, 1e-4), ("jammed", 1, 1e-4), ("jammed", 2, 1e-3)])
def test_fixed_pressure_converges_wherever_fire_does(kind, seed, p):
    """From random starts and from packings jammed at a higher pressure, FIRE and Newton at
    fixed pressure: where FIRE converges Newton does too (in a few hundred steps: a cycle of
    cell steps never ends), to a true minimum at the pressure asked for; from a jammed start
    (the basin nearby) to FIRE's enthalpy, and from a random one to an enthalpy within 2 %
    (the minima found from one random start differ)."""
    fmax = 1e-10
    start = pressure_start(kind, seed, p)
    results = {}
    for method in ("fire", "newton"):
        atoms = start.copy()
        atoms.calc = GranularCalculator()
        if method == "fire":
            assert FIRE(atoms, logfile=None, pressure=p).run(fmax=fmax, steps=2_000_000)
        else:
            opt = Newton(atoms, logfile=None, pressure=p)
            assert opt.run(fmax=fmax, steps=1000), opt.failures
            assert opt._cell_residual()[1] < fmax
            assert opt.counters().fallbacks == opt.n_fallbacks
        results[method] = atoms
    newton, fire = results["newton"], results["fire"]
    area = abs(np.linalg.det(newton.cell.array[:2, :2]))
    assert abs(pressure_of(newton) - p) < fmax * len(newton) / area
    assert_true_minimum(newton, fmax)
    tolerance = 1e-3 if kind == "jammed" else 2e-2
    assert abs(enthalpy(newton, p) / enthalpy(fire, p) - 1.0) < tolerance


# ------------------------------------------------------------------ rattlers and the skin
@pytest.mark.parametrize("skin", [0.0, 1e-10, 1e-6, None], ids=["0", "1e-10", "1e-6", "default"])
def test_kicked_rattlers_relax_for_any_skin(jammed, skin):
    """The rattlers of a relaxed jammed packing kicked by 0.02 and 0.05: Newton reaches the
    floor in a few steps whatever the list's skin (a rattler's move is capped by a length of
    the packing, not by the skin), back in the jammed minimum: the same backbone contacts
    and the same energy (the rattlers free again)."""
    start, alpha = jammed
    rattler = rattler_mask(start)
    assert rattler.any()
    rng = np.random.default_rng(7)
    for kick in (0.02, 0.05):
        atoms = start.copy()
        atoms.calc = GranularCalculator(alpha=alpha, skin=skin)
        direction = rng.normal(size=(int(rattler.sum()), 2))
        atoms.positions[rattler, :2] += kick * direction / np.linalg.norm(
            direction, axis=1)[:, None]
        opt = Newton(atoms, logfile=None)
        assert opt.run(fmax=1e-10, steps=100), (skin, kick, opt.nsteps, opt.failures)
        assert largest_force(atoms) < 1e-10
        assert backbone_pairs(atoms) == backbone_pairs(start)
        assert abs(atoms.get_potential_energy() / start.get_potential_energy() - 1) < 1e-9

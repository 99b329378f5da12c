"""ContactPrecon (ase_granular.optimize.precon) with ASE's PreconLBFGS and PreconFIRE: the package
FIRE's minima, the matrix against an independent assembly, the rebuild policy, bad input."""
import contextlib
import copy
import io
import pickle
import warnings

import numpy as np
import pytest
from ase import Atoms
from ase.calculators.emt import EMT
from ase.constraints import FixAtoms, FixCartesian
from ase.filters import UnitCellFilter
from ase.optimize.precon import PreconFIRE, PreconLBFGS
from reference import matscipy_contacts

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import contact_network, rattler_mask
from ase_granular.optimize import FIRE, fire_parameters
from ase_granular.optimize.precon import BLOCKS, ContactPrecon

OPTIMISERS = {
    "lbfgs-armijo": lambda atoms, precon: PreconLBFGS(atoms, precon=precon, logfile=None),
    "lbfgs-wolfe": lambda atoms, precon: PreconLBFGS(atoms, precon=precon, use_armijo=False,
                                                     logfile=None),
    "fire-armijo": lambda atoms, precon: PreconFIRE(atoms, precon=precon, logfile=None),
    "fire": lambda atoms, precon: PreconFIRE(atoms, precon=precon, use_armijo=False,
                                             logfile=None),
}
# PreconFIRE's Armijo test compares energies: its floor is near 1e-8 (see
# test_same_minimum_as_the_package_fire); the others are asked for 1e-8
FMAX = {"fire-armijo": 1e-7}
# the ones whose acceptance of a step does not hang on energy differences alone near the
# minimum (module docstring of ase_granular.optimize.precon: "Near the force floor")
DEEP = ("lbfgs-wolfe", "fire")


def largest_force(atoms):
    forces = atoms.get_forces()
    return float(np.sqrt(np.einsum("ij,ij->i", forces, forces).max()))


def with_calc(atoms, alpha=2.0):
    atoms = atoms.copy()
    atoms.calc = GranularCalculator(alpha=alpha)
    return atoms


def package_fire(atoms, fmax):
    assert FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=fmax, steps=10**6)


def run_quietly(opt, fmax, steps):
    """``opt.run`` with ASE's line-search prints swallowed; returns (converged, warnings)."""
    with warnings.catch_warnings(record=True) as caught, \
            contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("always")
        converged = opt.run(fmax=fmax, steps=steps)
    return converged, [str(w.message) for w in caught]


@pytest.fixture(scope="module", params=[2.0, 2.5], ids=["harmonic", "hertzian"])
def perturbed(request):
    """A perturbed minimum of 64 discs at phi = 0.88, and the package FIRE's minimum from it.

    Displacements of 1e-4 (typical overlaps are ~5e-2): from 1e-3, in one of 16 packings and
    perturbations tried, FIRE's inertia took it to a neighbouring minimum (2.8e-10 of E
    away) from the one all four ASE runs agreed on.
    """
    alpha = request.param
    atoms = random_packing(64, 0.88, seed=3)
    atoms.calc = GranularCalculator(alpha=alpha)
    package_fire(atoms, 1e-13)
    rng = np.random.default_rng(14)
    atoms.positions[:, :2] += 1e-4 * rng.standard_normal((len(atoms), 2))
    start = with_calc(atoms, alpha)
    reference = with_calc(start, alpha)
    package_fire(reference, 1e-13)
    return start, reference, alpha


def distance_to_minimum(atoms, reference):
    """``(F . H^+ F / 2, max_i |(H^+ F)_i|)``: the energy above the minimum and the distance
    from it that a residual force ``F`` implies (to first order), ``H`` the exact Hessian at
    the minimum, its zero modes (translations, rattlers) left out."""
    w, v = np.linalg.eigh(reference.calc.get_hessian(reference).toarray())
    f = v.T @ atoms.get_forces()[:, :2].reshape(-1)
    keep = w > 1e-9 * w.max()
    u = (v[:, keep] @ (f[keep] / w[keep])).reshape(-1, 2)
    return 0.5 * float(np.sum(f[keep] ** 2 / w[keep])), float(np.linalg.norm(u, axis=1).max())


def assert_same_minimum(atoms, reference, rtol):
    """The energy to ``rtol`` relative, or, where the residual force leaves more above the
    minimum, to twice that (:func:`distance_to_minimum`); the same contacts between
    backbone discs, the backbone where the minimum's is up to a translation (to 1e-9, or
    twice the distance the residual force implies)."""
    e, e_ref = atoms.get_potential_energy(), reference.get_potential_energy()
    assert e_ref > 0
    excess, distance = distance_to_minimum(atoms, reference)
    allowed = max(rtol * e_ref, 2.0 * excess)
    assert abs(e - e_ref) <= allowed, ((e - e_ref) / e_ref, allowed / e_ref)
    # a rattler may rest anywhere in its cage, touching a neighbour or not
    backbone = ~rattler_mask(reference)

    def backbone_pairs(a):
        return {(i, j) for i, j in contact_network(a).pairs() if backbone[i] and backbone[j]}

    assert backbone_pairs(atoms) == backbone_pairs(reference)
    # up to a rigid translation: the minima are defined up to one, and where the rattlers
    # end differs, so does the recoil of the backbone (the optimisers keep the sum of all
    # displacements, as the forces sum to 0)
    shift = (atoms.positions - reference.positions)[backbone, :2]
    moved = np.linalg.norm(shift - shift.mean(axis=0), axis=1).max()
    assert moved <= max(1e-9, 2.0 * distance), (moved, distance)


# ------------------------------------------------------------------ FIRE's minima
@pytest.mark.parametrize("name", list(OPTIMISERS))
def test_same_minimum_as_the_package_fire(perturbed, name):
    """To fmax 1e-8 (PreconFIRE's Armijo test: 1e-7, below): the energy to 1e-12 relative,
    or where the residual force leaves more above the minimum, to twice that excess
    (F . H^+ F / 2: up to ~1e-11 of E for the softer Hertzian packing at 1e-8); the same
    contacts; the backbone where FIRE's is, up to a translation, to twice the distance the
    residual force implies.

    PreconFIRE's ``use_armijo`` test compares the energy decrease ``0.1 dt**2 F . P^-1 F``
    with the energy's rounding (module docstring of ase_granular.optimize.precon); at max|F| ~ 1e-8
    here the decrease is ~4e-17 against a resolution of ~1e-16, so whether it reaches
    1e-8 is a matter of rounding (it did in 10 of 12 packings and perturbations of 1e-3
    tried).
    """
    start, reference, alpha = perturbed
    atoms = with_calc(start, alpha)
    precon = ContactPrecon()
    opt = OPTIMISERS[name](atoms, precon)
    fmax = FMAX.get(name, 1e-8)
    converged, caught = run_quietly(opt, fmax, 2000)
    assert converged, caught
    assert largest_force(atoms) < fmax
    assert_same_minimum(atoms, reference, 1e-12)
    assert 1 <= precon.n_builds <= precon.n_calls
    assert precon.n_solves >= opt.nsteps


def test_the_preconditioner_pays(perturbed):
    """Near a minimum PreconLBFGS takes a fraction of the steps it takes unpreconditioned
    (measured: 13 against 70 harmonic, 8 against 55 Hertzian), PreconFIRE fewer."""
    start, _, alpha = perturbed
    for make, fmax, ratio in ((OPTIMISERS["lbfgs-armijo"], 1e-8, 0.4),
                              (OPTIMISERS["fire"], 1e-8, 0.9)):
        steps = []
        for precon in (ContactPrecon(), None):
            opt = make(with_calc(start, alpha), precon)
            converged, caught = run_quietly(opt, fmax, 5000)
            assert converged, caught
            steps.append(opt.nsteps)
        assert steps[0] <= ratio * steps[1], steps


@pytest.mark.parametrize("name", DEEP)
def test_same_minimum_at_the_force_floor(perturbed, name):
    """The optimisers that do not stop on energy noise reach fmax 1e-11, and E to 1e-13."""
    start, reference, alpha = perturbed
    atoms = with_calc(start, alpha)
    converged, caught = run_quietly(OPTIMISERS[name](atoms, ContactPrecon()), 1e-11, 5000)
    assert converged, caught
    assert largest_force(atoms) < 1e-11
    assert_same_minimum(atoms, reference, 1e-13)


@pytest.mark.parametrize("name", list(OPTIMISERS))
def test_relaxes_a_random_packing(name):
    """From random (huge overlaps, the contact network changing at every step) to 1e-8."""
    atoms = random_packing(64, 0.88, seed=5)
    atoms.calc = GranularCalculator()
    fmax = FMAX.get(name, 1e-8)
    converged, caught = run_quietly(OPTIMISERS[name](atoms, ContactPrecon()), fmax, 5000)
    assert converged, caught
    assert largest_force(atoms) < fmax


@pytest.mark.parametrize("block", ["normal", "isotropic"])
def test_rattlers_and_translations_are_regular(block):
    """A jammed packing near p = 1e-3 has rattlers: P stays positive definite and PreconLBFGS
    reaches the package FIRE's minimum from a perturbation of it."""
    atoms = random_packing(64, 0.84, seed=2)
    atoms.calc = GranularCalculator()
    jam(atoms, 1e-3)
    package_fire(atoms, 1e-13)
    rattler = rattler_mask(atoms)
    assert rattler.any()
    rng = np.random.default_rng(1)
    atoms.positions[~rattler, :2] += 1e-4 * rng.standard_normal((int((~rattler).sum()), 2))
    start = with_calc(atoms)
    reference = with_calc(start)
    package_fire(reference, 1e-13)
    precon = ContactPrecon(block=block)
    converged, caught = run_quietly(PreconLBFGS(start, precon=precon, use_armijo=False,
                                                logfile=None), 1e-11, 5000)
    assert converged, caught
    assert_same_minimum(start, reference, 1e-12)
    assert np.linalg.eigvalsh(precon.asarray()).min() > 0.5 * precon.mu0 * precon.s


def test_fixed_discs_stay_and_the_rest_relaxes():
    atoms = random_packing(64, 0.88, seed=8)
    atoms.calc = GranularCalculator()
    held = [0, 5, 17]
    atoms.set_constraint(FixAtoms(indices=held))
    before = atoms.positions[held].copy()
    precon = ContactPrecon()
    converged, caught = run_quietly(PreconLBFGS(atoms, precon=precon, logfile=None), 1e-8, 5000)
    assert converged, caught
    assert np.array_equal(atoms.positions[held], before)
    assert largest_force(atoms) < 1e-8           # ASE's forces: zero on the fixed discs
    P = precon.asarray().reshape(64, 3, 64, 3)
    for d in held:                               # decoupled rows: s I
        row = P[d].copy()
        assert np.array_equal(row[:, d], precon.s * np.eye(3))
        row[:, d] = 0.0
        assert not row.any()


# ------------------------------------------------------------------ the matrix
def brute_force_precon(atoms, mu0, block, alpha=2.0, k=1.0, cap=100.0, fixed=()):
    """P of the module docstring, entry by entry, from contacts found by matscipy."""
    n = len(atoms)
    radii = atoms.arrays["radius"]
    i, j, D = matscipy_contacts(atoms.positions, atoms.cell.array, radii)
    weights = []
    blocks = []
    for a, b, branch in zip(i, j, D):
        if a == b:
            continue
        d = float(np.hypot(*branch))
        delta = radii[a] + radii[b] - d
        w = k * (alpha - 1.0) * delta ** (alpha - 2.0)
        nrm = branch / d
        weights.append(w)
        blocks.append((a, b, np.outer(nrm, nrm) if block == "normal" else np.eye(2)))
    weights = np.array(weights)
    if alpha < 2.0:
        weights = np.minimum(weights, cap * np.median(weights))
    s = float(np.median(weights))
    P = np.zeros((3 * n, 3 * n))
    free = np.ones(n, dtype=bool)
    free[list(fixed)] = False
    for w, (a, b, unit) in zip(weights, blocks):
        K = w * unit
        xa, xb = slice(3 * a, 3 * a + 2), slice(3 * b, 3 * b + 2)
        if free[a]:
            P[xa, xa] += K
        if free[b]:
            P[xb, xb] += K
        if free[a] and free[b]:
            P[xa, xb] -= K
            P[xb, xa] -= K
    for c in range(n):
        for r in range(3):
            P[3 * c + r, 3 * c + r] += s if (r == 2 or not free[c]) else mu0 * s
    return P, s


@pytest.mark.parametrize("block", ["normal", "isotropic"])
@pytest.mark.parametrize("alpha", [2.0, 2.5, 1.5])
@pytest.mark.parametrize("tilt", [0.0, 0.37])
def test_matrix_is_the_contact_laplacian(block, alpha, tilt):
    atoms = random_packing(48, 0.9, tilt=tilt, seed=21)
    atoms.positions[:7, :2] += 3.0 * atoms.cell.array[1, :2]      # unwrapped discs
    atoms.calc = GranularCalculator(k=2.5, alpha=alpha)
    precon = ContactPrecon(mu0=3e-3, block=block)
    precon.make_precon(atoms)
    P = precon.asarray()
    expected, s = brute_force_precon(atoms, 3e-3, block, alpha=alpha, k=2.5)
    assert precon.s == pytest.approx(s, rel=1e-12)
    assert np.abs(P - expected).max() <= 1e-12 * np.abs(expected).max()
    assert np.array_equal(P, P.T)                                     # symmetric, exactly
    eig = np.linalg.eigvalsh(P)
    assert eig.min() >= precon.mu0 * precon.s * (1 - 1e-9)           # L >= 0, plus the shift
    # solve and Pdot are P^-1 and P
    x = np.random.default_rng(0).standard_normal(3 * len(atoms))
    assert np.allclose(precon.Pdot(x), P @ x, rtol=0, atol=1e-12 * np.abs(P @ x).max())
    y = precon.solve(x)
    assert np.abs(P @ y - x).max() <= 1e-10 * np.abs(x).max()
    assert precon.dot(x, x) == pytest.approx(x @ P @ x, rel=1e-12)


def test_matrix_with_fixed_discs():
    atoms = random_packing(48, 0.9, seed=4)
    atoms.calc = GranularCalculator()
    held = [2, 3, 30]
    atoms.set_constraint(FixAtoms(indices=held))
    for block in ("normal", "isotropic"):
        precon = ContactPrecon(block=block)
        precon.make_precon(atoms)
        expected, _ = brute_force_precon(atoms, precon.mu0, block, fixed=held)
        assert np.abs(precon.asarray() - expected).max() <= 1e-12 * np.abs(expected).max()


def test_translations_are_not_moved():
    """A sum of pair forces has no net part, and P^-1 keeps it so (translations are an
    eigenvector of P)."""
    atoms = random_packing(64, 0.88, seed=9)
    atoms.calc = GranularCalculator()
    precon = ContactPrecon()
    precon.make_precon(atoms)
    step = precon.solve(atoms.get_forces().reshape(-1)).reshape(-1, 3)
    assert np.abs(step.sum(axis=0)).max() < 1e-12 * np.abs(step).sum()
    assert not step[:, 2].any()


def test_no_contacts():
    """No contacts: P is the scaled identity (s = phi'' at an overlap of 1 % of a diameter)."""
    atoms = random_packing(16, 0.05, seed=1)
    grid = np.stack([np.arange(16) % 4, np.arange(16) // 4], axis=1) + 0.5
    atoms.positions[:, :2] = grid * atoms.cell.array[0, 0] / 4       # 4 x 4, far apart
    atoms.calc = GranularCalculator(alpha=2.5)
    assert len(contact_network(atoms)) == 0
    precon = ContactPrecon()
    precon.make_precon(atoms)
    mean_radius = atoms.arrays["radius"].mean()
    assert precon.s == pytest.approx(1.5 * np.sqrt(0.02 * mean_radius), rel=1e-12)
    diagonal = np.tile([precon.mu0 * precon.s] * 2 + [precon.s], 16)
    assert np.array_equal(precon.asarray(), np.diag(diagonal))
    converged, _ = run_quietly(PreconLBFGS(atoms, precon=precon, logfile=None), 1e-8, 10)
    assert converged


# ------------------------------------------------------------------ rebuild policy
def _move_without_contact_change(atoms, size=1e-9):
    before = contact_network(atoms).pairs()
    atoms.positions[:, :2] += size * np.random.default_rng(3).standard_normal((len(atoms), 2))
    assert contact_network(atoms).pairs() == before


def test_rebuilt_only_when_the_contacts_change_or_it_is_old():
    atoms = random_packing(64, 0.88, seed=3)
    atoms.calc = GranularCalculator()
    package_fire(atoms, 1e-10)
    precon = ContactPrecon(rebuild_fraction=0.0, max_age=4)
    precon.make_precon(atoms)
    precon.make_precon(atoms)
    first = precon.P
    for _ in range(2):
        _move_without_contact_change(atoms)
        precon.make_precon(atoms)
    assert precon.n_builds == 1 and precon.n_calls == 4
    assert precon.P is first                                  # the same matrix and factors
    _move_without_contact_change(atoms)
    precon.make_precon(atoms)                                 # 4 calls since the build
    assert precon.n_builds == 2
    precon.make_precon(atoms, reinitialize=True)
    assert precon.n_builds == 3
    # a contact broken: rebuilt at once
    network = contact_network(atoms)
    c = int(np.argmin(network.overlap))
    atoms.positions[network.j[c], :2] += 1.01 * network.overlap[c] * \
        network.branch[c] / network.distance[c]
    assert len(contact_network(atoms)) == len(network) - 1
    precon.make_precon(atoms)
    assert precon.n_builds == 4
    # a different calculator model: rebuilt
    atoms.calc = GranularCalculator(alpha=2.5)
    precon.make_precon(atoms)
    assert precon.n_builds == 5


def test_rebuild_fraction_and_no_age_limit():
    atoms = random_packing(64, 0.88, seed=3)
    atoms.calc = GranularCalculator()
    package_fire(atoms, 1e-10)
    precon = ContactPrecon(rebuild_fraction=0.05, max_age=None)
    precon.make_precon(atoms)
    for _ in range(30):
        _move_without_contact_change(atoms)
        precon.make_precon(atoms)
    network = contact_network(atoms)
    c = int(np.argmin(network.overlap))
    atoms.positions[network.j[c], :2] += 1.01 * network.overlap[c] * \
        network.branch[c] / network.distance[c]
    precon.make_precon(atoms)          # one contact of ~150 changed: within 5 %
    assert precon.n_builds == 1
    precon2 = ContactPrecon(rebuild_fraction=0.05)
    precon2.make_precon(atoms)
    atoms.positions[:, :2] += 0.05 * np.random.default_rng(2).standard_normal((64, 2))
    precon2.make_precon(atoms)         # many changed
    assert precon2.n_builds == 2


def test_copy_is_unbuilt_with_the_same_parameters_and_deepcopy_keeps_the_matrix():
    for block in BLOCKS:
        precon = ContactPrecon(mu0=0.05, block=block, rebuild_fraction=0.1, max_age=None)
        atoms = random_packing(32, 0.9, seed=1)
        atoms.calc = GranularCalculator()
        precon.make_precon(atoms)
        other = precon.copy()
        assert repr(other) == repr(precon)
        assert other.n_builds == 0
        with pytest.raises(RuntimeError, match="make_precon"):
            other.solve(np.zeros(96))
        x = np.random.default_rng(1).standard_normal(96)
        for twin in (copy.deepcopy(precon), pickle.loads(pickle.dumps(precon))):
            assert np.array_equal(twin.asarray(), precon.asarray())
            assert np.array_equal(twin.solve(x), precon.solve(x))
            twin.make_precon(atoms)                # same contacts: not rebuilt
            assert twin.n_builds == precon.n_builds == 1


# ------------------------------------------------------------------ bad input
def test_bad_input_raises_a_clear_error():
    atoms = random_packing(32, 0.9, seed=1)
    with pytest.raises(TypeError, match="GranularCalculator"):
        ContactPrecon().make_precon(atoms)                 # no calculator
    metal = Atoms("Cu4", positions=np.eye(4, 3) * 2.5, cell=[10, 10, 10], pbc=True)
    metal.calc = EMT()
    with pytest.raises(TypeError, match="GranularCalculator.*got EMT"):
        ContactPrecon().make_precon(metal)
    with pytest.raises(TypeError, match="GranularCalculator"):
        PreconLBFGS(metal, precon=ContactPrecon(), logfile=None).run(fmax=1e-3, steps=3)
    with pytest.raises(TypeError, match="GranularCalculator"):
        PreconFIRE(metal, precon=ContactPrecon(), logfile=None).run(fmax=1e-3, steps=3)
    atoms.calc = GranularCalculator()
    with pytest.raises(TypeError, match="filters"):
        ContactPrecon().make_precon(UnitCellFilter(atoms))
    with pytest.raises(TypeError, match="filters"):
        PreconLBFGS(atoms, precon=ContactPrecon(), variable_cell=True,
                    logfile=None).run(fmax=1e-3, steps=3)
    constrained = atoms.copy()
    constrained.calc = GranularCalculator()
    constrained.set_constraint(FixCartesian(0, mask=(False, False, True)))
    with pytest.raises(TypeError, match="FixAtoms"):
        ContactPrecon().make_precon(constrained)
    precon = ContactPrecon()
    with pytest.raises(RuntimeError, match="make_precon"):
        precon.solve(np.zeros(96))
    precon.make_precon(atoms)
    with pytest.raises(ValueError, match="3 N = 96"):
        precon.solve(np.zeros(64))
    for kwargs in ({"mu0": 0.0}, {"mu0": np.nan}, {"block": "full"}, {"max_age": 0},
                   {"max_age": 2.5}, {"rebuild_fraction": 1.0}, {"rebuild_fraction": -0.1},
                   {"stiffness_cap": 0.5}):
        with pytest.raises(ValueError):
            ContactPrecon(**kwargs)


# ------------------------------------------------------------------ coincident discs
@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("seed", [2, 5, 11])
def test_coincident_discs_give_a_positive_definite_preconditioner_and_a_minimum(block, seed):
    """Two discs at one point have no contact direction (the calculator gives them zero
    mutual force): the matrix stays finite and positive definite, and the run converges."""
    atoms = random_packing(30, 0.9, seed=seed)
    atoms.calc = GranularCalculator()
    atoms.positions[1] = atoms.positions[0]
    precon = ContactPrecon(block=block)
    precon.make_precon(atoms)
    P = precon.asarray()
    assert np.all(np.isfinite(P))
    assert np.linalg.eigvalsh(0.5 * (P + P.T)).min() > 0.0
    opt = PreconLBFGS(atoms, precon=ContactPrecon(block=block), logfile=None)
    with contextlib.redirect_stdout(io.StringIO()):      # ASE's line search may print
        assert opt.run(fmax=1e-6, steps=3000)
    assert np.abs(atoms.get_forces()).max() < 1e-6

"""Threaded kernels and minimisers: the serial results to round-off, deterministic, and the
thread setting's refusals.

The threaded kernels split the list into chunks (``threads.split_list``);
their sums are those of the serial kernel, associated differently.  Every
test here compares against the serial path in the same process, and most
run the threaded path on small systems (``min_discs=0``) and more chunks
than the machine has threads (a plan's chunks need not match them).
"""
import numpy as np
import pytest
from helpers import jammed
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ase_granular import GranularCalculator, kernels, quasistatic_shear, random_packing, threads
from ase_granular.analysis import rattler_mask
from ase_granular.modes import vibrational_modes
from ase_granular.cell import planar_cell
from ase_granular.optimize import FIRE, fire_parameters
from ase_granular.threads import split_list

EPS = np.finfo(float).eps


def _plan(calc, chunks):
    return calc.neighbour_list.chunk_plan(chunks)


def _pair_force_sums(atoms, view, virial=False):
    """Per disc (internal order) and component: the sum of the magnitudes of the pair forces
    it receives, and how many entries touch it (for the summation bound); with ``virial``,
    also the sum of the magnitudes ``|D| |f| / 2`` of its shares of the pair virials."""
    D = view.branch_vectors()
    d = np.hypot(D[:, 0], D[:, 1])
    delta = view.radius_n[view.i_p] + view.radius_n[view.j_p] - d
    c = np.where((delta > 0) & (d > 0), view.k * np.clip(delta, 0, None) ** (view.alpha - 1)
                 / np.where(d > 0, d, 1.0), 0.0)
    f = np.abs(c[:, None] * D)
    n = len(view.x_nc)
    total = np.zeros((n, 2))
    count = np.zeros(n)
    shares = np.zeros(n)
    for ends in (view.i_p, view.j_p):
        np.add.at(total, ends, f)
        np.add.at(count, ends, 1)
        np.add.at(shares, ends, 0.5 * d * np.hypot(f[:, 0], f[:, 1]))
    return (total, count, shares) if virial else (total, count)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 400), phi=st.floats(0.4, 1.3), tilt=st.floats(-3.0, 3.0),
       chunks=st.integers(2, 7), seed=st.integers(0, 2 ** 31 - 1),
       alpha=st.sampled_from([2.0, 2.5, 1.5]))
def test_threaded_kernels_equal_serial_to_round_off(n, phi, tilt, chunks, seed, alpha):
    atoms = random_packing(n, phi, tilt=tilt, seed=seed)
    atoms.calc = calc = GranularCalculator(alpha=alpha)
    atoms.get_forces()
    view = calc.pair_view(atoms)
    _, volume = planar_cell(atoms.cell.array, atoms.pbc)
    plan = _plan(calc, chunks)
    e1, f1, s1 = kernels.evaluate_energy_forces_stress(view, volume)
    e2, f2, s2 = kernels.evaluate_energy_forces_stress(view, volume, plan)
    # each force is the same pair terms summed in another order: |a - b| <= 2 gamma_m sum|f|
    total, count = _pair_force_sums(atoms, view)
    bound = 2.0 * (count[:, None] + 1) * EPS * total + 1e-300
    diff = np.abs(f1[:, :2] - f2[:, :2])[view.order_n]     # internal order
    assert np.all(diff <= bound), (diff - bound).max()
    scale = max(abs(e1), 1e-300)
    assert abs(e1 - e2) <= 4 * len(view.i_p) * EPS * scale
    np.testing.assert_allclose(s2, s1, rtol=0, atol=1e-12 * max(np.abs(s1).max(), 1e-300))
    ef1 = kernels.evaluate_energy_forces(view)
    ef2 = kernels.evaluate_energy_forces(view, plan)
    np.testing.assert_array_equal(ef2[1], f2)    # the same chunks give the same bits
    assert ef2[0] == e2 and ef1[0] == e1
    assert kernels.evaluate_energy(view, plan) == e2   # the energy alone: the same bits
    # per disc: the same shares of the same pair terms, summed in another order
    (en1, fd1, w1), (en2, fd2, w2) = kernels.evaluate_per_disc(view), \
        kernels.evaluate_per_disc(view, plan)
    _, _, shares = _pair_force_sums(atoms, view, virial=True)
    gamma = 2.0 * (count + 1) * EPS
    assert np.all(np.abs(fd1 - fd2)[view.order_n, :2] <= bound)
    assert np.all(np.abs(en1 - en2)[view.order_n] <= gamma * en1[view.order_n] + 1e-300)
    wdiff = np.abs(w1 - w2).reshape(-1, 4)[view.order_n]
    assert np.all(wdiff <= (gamma * shares)[:, None] + 1e-300)
    np.testing.assert_array_equal(fd1[:, 2], 0.0)


def test_one_chunk_is_the_serial_kernel():
    atoms = random_packing(500, 0.9, tilt=0.3, seed=3)
    atoms.calc = calc = GranularCalculator(alpha=2.5)
    atoms.get_forces()
    view = calc.pair_view(atoms)
    _, volume = planar_cell(atoms.cell.array, atoms.pbc)
    serial = kernels.evaluate_energy_forces_stress(view, volume)
    one = kernels.evaluate_energy_forces_stress(view, volume, _plan(calc, 1))
    for a, b in zip(serial, one):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(kernels.evaluate_per_disc(view), kernels.evaluate_per_disc(view,
                                                                            _plan(calc, 1))):
        np.testing.assert_array_equal(a, b)


def test_same_chunks_same_bits_and_copies_agree():
    atoms = random_packing(3000, 0.88, tilt=0.2, seed=5)
    with threads.threads(2, min_discs=0):
        atoms.calc = GranularCalculator()
        first = (atoms.get_potential_energy(), atoms.get_forces(), atoms.get_stress())
        for _ in range(3):
            atoms.calc.reset()
            again = (atoms.get_potential_energy(), atoms.get_forces(), atoms.get_stress())
            for a, b in zip(first, again):
                np.testing.assert_array_equal(a, b)
        copy = atoms.copy()
        copy.calc = atoms.calc.__copy__()
        np.testing.assert_array_equal(copy.get_forces(), first[1])


def test_reused_list_gives_a_fresh_lists_bits_when_threaded(rng):
    atoms = random_packing(2000, 0.9, seed=7)
    with threads.threads(2, min_discs=0):
        atoms.calc = GranularCalculator()
        atoms.get_forces()
        atoms.positions[:, :2] += rng.uniform(-1e-3, 1e-3, (len(atoms), 2))
        reused = atoms.get_forces()
        assert atoms.calc.neighbour_list.builds == 1
        fresh = atoms.copy()
        fresh.calc = GranularCalculator()
        # a fresh list orders its discs from these positions: another plan, round-off
        np.testing.assert_allclose(fresh.get_forces(), reused, rtol=0, atol=1e-15)


def test_a_list_out_of_order_gets_one_chunk():
    i = np.array([0, 0, 1, 2, 3, 3, 4, 5], np.uint32)
    j = np.array([1, 2, 2, 3, 4, 5, 5, 6], np.uint32)
    plan = split_list(i, j, len(i), 7, 3)
    assert len(plan.e_lo) == 4 and plan.e_lo[-1] == len(i) and plan.d_lo[-1] == 7
    assert np.all(np.diff(plan.d_lo) >= 0) and plan.s_off[0] == 0
    shuffled = split_list(i[::-1].copy(), j[::-1].copy(), len(i), 7, 3)
    np.testing.assert_array_equal(shuffled.e_lo, [0, len(i)])
    np.testing.assert_array_equal(shuffled.d_lo, [0, 7])


def test_a_plan_of_another_list_is_refused():
    a = random_packing(300, 0.9, seed=1)
    b = random_packing(200, 0.9, seed=1)
    for atoms in (a, b):
        atoms.calc = GranularCalculator()
        atoms.get_forces()
    with pytest.raises(ValueError, match="another list"):
        kernels.evaluate_energy_forces(a.calc.pair_view(a), _plan(b.calc, 2))


FMAX = 1e-13


def _shear_run(atoms, n_threads):
    atoms = atoms.copy()
    atoms.calc = GranularCalculator()
    steps = []

    def keep(record, a):
        steps.append((a.positions.copy(), rattler_mask(a),
                      vibrational_modes(a).eigenvalues[0] if n_threads == 1 else None))

    with threads.threads(n_threads, min_discs=0):
        records = quasistatic_shear(atoms, 0.02, 1e-3, progress=False, fmax=FMAX,
                                    callback=keep)
    return np.array([r["shear_stress"] for r in records]), steps


@pytest.mark.parametrize("seed", [2, 3])
def test_aqs_threaded_follows_serial_through_the_first_stress_drop(seed):
    start = jammed(128, seed=seed, pressure=1e-3)
    stress1, steps1 = _shear_run(start, 1)
    stress2, steps2 = _shear_run(start, 2)
    peak = np.maximum.accumulate(stress1)
    drops = np.flatnonzero((np.diff(stress1) < -0.1 * peak[-1]) & (stress1[:-1] == peak[:-1])
                           & (stress1[:-1] > 0))
    assert len(drops), "no stress drop in the window: choose another packing"
    through = drops[0] + 2           # the step after the drop included
    np.testing.assert_allclose(stress2[:through], stress1[:through], rtol=0, atol=1e-12)
    # the discs the forces hold, to within where a relaxation may stop: a
    # force below fmax on each disc leaves the packing up to |F| / lambda_min
    # from the minimum (lambda_min the lowest backbone mode past the two rigid
    # translations, which are free: the runs' translations differ by 1e-8),
    # whatever the threads; a rattler sits anywhere in its cage (no force
    # tells), so it is no result
    for (a, ra, lowest), (b, rb, _) in zip(steps1[:through], steps2[:through]):
        np.testing.assert_array_equal(ra, rb)
        moved = (b - a)[~ra, :2]
        ball = 2.0 * np.sqrt(2.0 * (~ra).sum()) * FMAX / lowest
        assert np.abs(moved - moved.mean(axis=0)).max() <= max(ball, 1e-12)


def test_fire_threaded_equals_serial_to_round_off_fixed_and_free_cell():
    base = random_packing(600, 0.88, tilt=0.1, seed=4)
    out = {}
    for n_threads in (1, 2):
        atoms = base.copy()
        atoms.calc = GranularCalculator()
        with threads.threads(n_threads, min_discs=0):
            FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=1e-3, steps=2000)
            fixed = atoms.positions.copy()
            FIRE(atoms, logfile=None, pressure=2e-3, **fire_parameters(atoms)).run(
                fmax=1e-3, steps=200)
        out[n_threads] = fixed, atoms.positions.copy(), atoms.cell.array.copy()
    for a, b in zip(out[1], out[2]):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def test_sweep_tasks_run_one_thread():
    from ase_granular.sweep import Sweep, tasks
    seen = []

    def workflow(task):
        seen.append(threads.get_threads())
        return {}, random_packing(4, 0.5, seed=0)

    (task,) = Sweep("jam", {"seed": [0]}, {"n": 4}).tasks()
    with threads.threads(2):
        record = tasks._run_remote(workflow, task, None, None)   # what a Dask worker runs
        assert threads.get_threads() == 2
        assert tasks._run(workflow, task, None)["status"] == "ok"  # a serial sweep
    assert record["status"] == "ok", record
    assert seen == [1, 1]


@pytest.mark.parametrize("bad, error", [(0, ValueError), (-1, ValueError), (10 ** 6, ValueError),
                                        (1.5, TypeError), ("2", TypeError), (True, TypeError),
                                        (None, TypeError)])
def test_bad_thread_counts_are_refused(bad, error):
    before = threads.get_threads()
    with pytest.raises(error, match="threads"):
        threads.set_threads(bad)
    assert threads.get_threads() == before


def test_more_threads_than_cores_gives_that_many_chunks():
    atoms = random_packing(500, 0.9, seed=4)
    atoms.calc = GranularCalculator()
    view = atoms.calc.pair_view(atoms)
    with threads.threads(7, min_discs=0):
        atoms.calc.reset()        # else ASE's cache answers, with the serial forces
        forces = atoms.calc.get_forces(atoms)
        assert len(atoms.calc.chunk_plan().e_lo) == 8
    np.testing.assert_array_equal(forces, kernels.evaluate_energy_forces(view, _plan(
        atoms.calc, 7))[1])


def test_bad_min_discs_is_refused():
    with pytest.raises(ValueError, match="min_discs"):
        threads.set_threads(1, min_discs=-3)


def test_the_environment_variable(monkeypatch):
    monkeypatch.setenv("ASE_GRANULAR_THREADS", "1")
    assert threads._from_environment() == 1
    monkeypatch.setenv("ASE_GRANULAR_THREADS", "many")
    with pytest.raises(ValueError, match="ASE_GRANULAR_THREADS"):
        threads._from_environment()
    monkeypatch.setenv("ASE_GRANULAR_THREADS", "0")
    with pytest.raises(ValueError, match="ASE_GRANULAR_THREADS"):
        threads._from_environment()


def test_the_size_variable(monkeypatch):
    monkeypatch.setenv("ASE_GRANULAR_MIN_DISCS", "0")
    assert threads._min_discs_from_environment() == 0
    monkeypatch.delenv("ASE_GRANULAR_MIN_DISCS")
    assert threads._min_discs_from_environment() == threads.MIN_DISCS
    for bad in ("-1", "1e3", "lots"):
        monkeypatch.setenv("ASE_GRANULAR_MIN_DISCS", bad)
        with pytest.raises(ValueError, match="ASE_GRANULAR_MIN_DISCS"):
            threads._min_discs_from_environment()


def test_small_systems_stay_serial():
    atoms = random_packing(100, 0.9, seed=1)
    atoms.calc = GranularCalculator()
    atoms.get_forces()
    with threads.threads(2, min_discs=threads.MIN_DISCS):
        assert atoms.calc.chunk_plan() is None
    with threads.threads(2, min_discs=0):
        assert len(atoms.calc.chunk_plan().e_lo) == 3
    with threads.threads(1, min_discs=0):
        assert atoms.calc.chunk_plan() is None


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 300), phi=st.floats(0.5, 1.3), tilt=st.floats(-3.0, 3.0),
       chunks=st.integers(2, 6), seed=st.integers(0, 2 ** 31 - 1),
       alpha=st.sampled_from([2.0, 2.5]), ndim=st.sampled_from([2, 3]),
       subset=st.booleans())
def test_threaded_hessian_is_the_serial_one(n, phi, tilt, chunks, seed, alpha, ndim, subset):
    from ase_granular import hessian
    atoms = random_packing(n, phi, tilt=tilt, seed=seed)
    atoms.calc = calc = GranularCalculator(alpha=alpha)
    atoms.get_forces()
    discs = np.arange(n)[::2] if subset else None
    serial = hessian.hessian_matrix(calc, atoms, ndim=ndim, discs=discs)
    plan = _plan(calc, chunks)
    pairs = calc.pair_view(atoms)
    index, kept = hessian.disc_index(n, discs)
    data, indices, indptr = hessian.hessian_csr_threaded(
        pairs, index, kept, ndim, *hessian._workspace(n, len(pairs.i_p)), *plan)
    np.testing.assert_array_equal(indptr, serial.indptr)
    np.testing.assert_array_equal(indices, serial.indices)
    # off the diagonal blocks the same bits; on them the same sums, associated otherwise
    rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    off = rows // ndim != indices // ndim
    np.testing.assert_array_equal(data[off], serial.data[off])
    # a diagonal block sums a row's m contact blocks: two orders differ by 2 gamma_m sum|K|
    scale = np.abs(serial.data).max() if len(serial.data) else 1.0
    m = max(int(np.diff(indptr).max()) // 2, 1) if len(indptr) > 1 else 1
    np.testing.assert_allclose(data[~off], serial.data[~off], rtol=0,
                               atol=2 * (m + 1) * m * EPS * max(scale, 1e-300))


def test_the_calculators_hessian_uses_the_threads():
    atoms = random_packing(400, 0.9, seed=2)
    atoms.calc = GranularCalculator()
    serial = atoms.calc.get_hessian(atoms).toarray()
    with threads.threads(2, min_discs=0):
        threaded = atoms.calc.get_hessian(atoms).toarray()
    np.testing.assert_allclose(threaded, serial, rtol=0, atol=1e-14)

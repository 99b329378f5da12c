"""The compiled FIRE: ASE's algorithm step for step, the same minima, ASE's interface."""
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ase.io import Trajectory
from ase.optimize import FIRE as AseFIRE

from ase_granular import GranularCalculator, random_packing
from ase_granular.optimize import FIRE


def relaxed_pair(n, phi, seed, optimizer, fmax=1e-10, **kw):
    atoms = random_packing(n, phi, seed=seed, **kw)
    atoms.calc = GranularCalculator()
    opt = optimizer(atoms, logfile=None)
    assert opt.run(fmax=fmax, steps=50000)
    return atoms, opt


def contact_set(atoms):
    pv = atoms.calc.pair_view(atoms)
    from ase_granular.kernels import contact_mask
    mask = contact_mask(pv)
    i, j = pv.user_pairs()
    return {(min(a, b), max(a, b)) for a, b in zip(i[mask], j[mask])}


def test_same_steps_as_ase_fire():
    a = random_packing(128, 0.9, seed=3)
    a.calc = GranularCalculator(alpha=2.5)
    b = a.copy()
    b.calc = GranularCalculator(alpha=2.5)
    ours, theirs = FIRE(a, logfile=None), AseFIRE(b, logfile=None)
    for target in (1, 2, 7, 30, 80):
        ours.run(fmax=1e-30, steps=target - ours.nsteps)
        theirs.run(fmax=1e-30, steps=target - theirs.nsteps)
        assert ours.nsteps == theirs.nsteps == target
        # round-off differences only (they grow slowly along the trajectory)
        assert np.abs(a.positions - b.positions).max() < 1e-11
        assert ours.dt == pytest.approx(theirs.dt, rel=1e-14)
        assert ours.a == pytest.approx(theirs.a, rel=1e-14)


def test_converges_and_reaches_fmax():
    atoms, opt = relaxed_pair(256, 0.9, 5, FIRE)
    assert np.linalg.norm(atoms.get_forces(), axis=1).max() < 1e-10
    assert atoms.calc.neighbour_list.builds > 1     # the loop left to rebuild, and went on


def test_same_minimum_from_a_perturbed_minimum(rng):
    base, _ = relaxed_pair(256, 0.92, 6, AseFIRE)
    start = base.copy()
    start.positions[:, :2] += rng.normal(scale=1e-3, size=(len(base), 2))
    mins = []
    for optimizer in (FIRE, AseFIRE):
        atoms = start.copy()
        atoms.calc = GranularCalculator()
        assert optimizer(atoms, logfile=None).run(fmax=1e-11, steps=50000)
        mins.append(atoms)
    e1, e2 = (m.get_potential_energy() for m in mins)
    assert e1 > 0
    assert e1 == pytest.approx(e2, rel=1e-10)
    assert contact_set(mins[0]) == contact_set(mins[1])


def test_random_starts_give_the_same_statistics():
    """Dense packings are chaotic under FIRE; compare final energy and contacts over seeds."""
    stats = {FIRE: [], AseFIRE: []}
    for seed in range(20):
        for optimizer in stats:
            atoms, _ = relaxed_pair(64, 0.9, 100 + seed, optimizer, fmax=1e-9)
            stats[optimizer].append((atoms.get_potential_energy() / len(atoms),
                                     len(contact_set(atoms)) / len(atoms)))
    ours, theirs = np.array(stats[FIRE]), np.array(stats[AseFIRE])
    for col in range(2):
        spread = np.std(theirs[:, col]) / np.sqrt(len(theirs))
        assert abs(ours[:, col].mean() - theirs[:, col].mean()) < 4 * spread + 1e-12
    # most seeds end in the very same minimum
    same = np.isclose(ours[:, 0], theirs[:, 0], rtol=1e-8)
    assert same.sum() >= 10


def test_logfile_trajectory_and_observers(tmp_path):
    atoms = random_packing(64, 0.9, seed=9)
    atoms.calc = GranularCalculator()
    seen = []
    log = tmp_path / "fire.log"
    opt = FIRE(atoms, logfile=str(log), trajectory=str(tmp_path / "fire.traj"))
    opt.attach(lambda: seen.append(atoms.get_potential_energy()))
    assert opt.run(fmax=1e-6, steps=5000)
    lines = log.read_text().splitlines()
    assert len(lines) == opt.nsteps + 2                  # header + step 0 + one per step
    with Trajectory(str(tmp_path / "fire.traj")) as traj:
        assert len(traj) == opt.nsteps + 1
        assert traj[-1].get_potential_energy() == pytest.approx(atoms.get_potential_energy(),
                                                                rel=1e-14)
    assert len(seen) == opt.nsteps + 1


def test_images_of_the_users_discs_are_kept():
    atoms = random_packing(64, 0.9, seed=2, tilt=0.3)
    atoms.positions[:, :2] += 40.0                        # far outside the cell
    atoms.calc = GranularCalculator()
    start = atoms.positions.copy()
    FIRE(atoms, logfile=None).run(fmax=1e-8)
    assert np.abs(atoms.positions - start).max() < 5.0    # moved, but not wrapped back
    assert np.all(atoms.positions[:, 2] == start[:, 2])


def test_refuses_what_it_cannot_do():
    from ase.constraints import FixAtoms
    from ase.calculators.lj import LennardJones
    from ase.filters import FrechetCellFilter
    atoms = random_packing(16, 0.9, seed=1)
    atoms.calc = LennardJones()
    with pytest.raises(TypeError, match="GranularCalculator"):
        FIRE(atoms)
    atoms.calc = GranularCalculator()
    from ase_granular.optimize import Newton
    for optimizer, alternative in ((FIRE, "ase.optimize.FIRE"), (Newton, "ase.optimize.BFGS")):
        # a filter: the message points to pressure= and to an ASE optimiser
        with pytest.raises(TypeError, match=rf"not on a FrechetCellFilter: .* "
                           rf"{optimizer.__name__}\(atoms, pressure=p\).*{alternative}"):
            optimizer(FrechetCellFilter(atoms))
    atoms.set_constraint(FixAtoms([0]))
    with pytest.raises(ValueError, match="constraints"):
        FIRE(atoms)


@pytest.mark.parametrize("pressure", [1e-2, 1e-3])
def test_fixed_pressure_relaxation(pressure):
    """With the cell free in the plane, the stress becomes -p I and the forces vanish."""
    atoms = random_packing(64, 0.88, seed=4, tilt=0.05, lz=2.0)
    atoms.calc = GranularCalculator()
    lz = atoms.cell[2].copy()
    opt = FIRE(atoms, logfile=None, pressure=pressure)
    assert opt.run(fmax=1e-10, steps=300000)
    s = atoms.get_stress() * atoms.cell[2, 2]            # energy per area
    area = abs(np.linalg.det(atoms.cell.array[:2, :2]))
    tol = 1e-10 * len(atoms) / area * 2                   # fmax * cell_factor / A (see docs)
    assert abs(-s[0] - pressure) < tol and abs(-s[1] - pressure) < tol
    assert abs(s[5]) < tol
    assert np.linalg.norm(atoms.get_forces(), axis=1).max() < 1e-10
    assert np.array_equal(atoms.cell[2], lz) and atoms.cell[0, 1] == 0.0


def test_fixed_pressure_with_a_fixed_shape():
    """cell_mask=(True, True, False): the tilt is frozen, the normal stresses reach -p."""
    atoms = random_packing(64, 0.9, seed=5, tilt=0.2)
    atoms.calc = GranularCalculator(alpha=2.5)
    tilt = atoms.cell[1, 0] / atoms.cell[0, 0]
    assert FIRE(atoms, logfile=None, pressure=1e-2, cell_mask=(True, True, False)).run(
        fmax=1e-10, steps=300000)
    s = atoms.get_stress()
    assert s[0] == pytest.approx(-1e-2, rel=1e-6) and s[1] == pytest.approx(-1e-2, rel=1e-6)
    # F stays diagonal: the cell stretches in x and y, the tilt e = a2x / a1x is kept
    assert atoms.cell[1, 0] / atoms.cell[0, 0] == pytest.approx(tilt, rel=1e-12)
    assert abs(s[5]) > 1e-8          # the shear stress is not relaxed


def test_fixed_pressure_near_jamming_with_contact_time_steps():
    """p = 1e-5 converges with time steps from the contact stiffness (see FIRE's docs)."""
    from ase_granular import jam
    from ase_granular.optimize import fire_parameters
    atoms = random_packing(64, 0.86, seed=3)
    atoms.calc = GranularCalculator()
    jam(atoms, 1e-4)
    p = 1e-5
    assert FIRE(atoms, logfile=None, pressure=p, **fire_parameters(atoms)).run(
        fmax=1e-7 * p, steps=200000)
    s = atoms.get_stress()
    assert -(s[0] + s[1]) / 2 == pytest.approx(p, rel=1e-4)


@pytest.mark.parametrize("skin", [0.01, 0.05])
def test_list_expiry_near_a_minimum_matches_ase(skin):
    """Near a minimum the compiled loop skips the exact displacement check while a
    running bound allows it; with a small skin the list still expires during the run,
    at the same steps as under ASE's FIRE (same builds, same trajectory)."""
    atoms = random_packing(128, 0.9, seed=3)
    atoms.calc = GranularCalculator(skin=0.3)
    FIRE(atoms, logfile=None).run(fmax=1e-6)
    atoms.positions[:, :2] += np.random.default_rng(1).normal(scale=0.02, size=(128, 2))
    a, b = atoms.copy(), atoms.copy()
    a.calc, b.calc = GranularCalculator(skin=skin), GranularCalculator(skin=skin)
    FIRE(a, logfile=None).run(fmax=1e-30, steps=300)
    AseFIRE(b, logfile=None).run(fmax=1e-30, steps=300)
    assert a.calc.neighbour_list.builds == b.calc.neighbour_list.builds > 3
    assert np.abs(a.positions - b.positions).max() < 1e-11


# one FIRE step per run: the compiled loop returns (and boxes its results) thousands of times
# a second, so a Ctrl-C often lands in that boxing
_INTERRUPTED_FIRE = """
from ase_granular import GranularCalculator, random_packing
from ase_granular.optimize import FIRE, fire_parameters
atoms = random_packing(64, 0.9, seed=1)
atoms.calc = GranularCalculator()
opt = FIRE(atoms, logfile=None, **fire_parameters(atoms))
opt.run(fmax=1e-30, steps=1)
print("running", flush=True)
while True:
    opt.run(fmax=1e-30, steps=1)
"""


def test_ctrl_c_in_the_compiled_fire_is_a_clean_keyboard_interrupt():
    """A Ctrl-C at a random moment of FIRE runs ends in a KeyboardInterrupt: no crash, no
    SystemError.

    When the compiled loop returned its state as a named tuple, boxing it ran
    Python code (the class's ``__new__``) unchecked by numba, and about a
    third of such interrupts ended in a segmentation fault (9 of 30 measured);
    boxing a returned array still does, and without ``FIRE.run``'s guard
    (:mod:`ase_granular.interrupts`) about half of them ended in a SystemError
    (14 of 30).  12 clean ends in a row would then happen by chance less than
    once in 4000.
    """
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    chance = random.Random(7)
    for _ in range(12):
        proc = subprocess.Popen([sys.executable, "-c", _INTERRUPTED_FIRE], env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            assert proc.stdout.readline().strip() == "running"
            try:
                proc.wait(timeout=chance.uniform(0.02, 0.2))
            except subprocess.TimeoutExpired:
                pass
            proc.send_signal(signal.SIGINT)
            try:
                _, err = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                pytest.fail("the interrupt was lost: FIRE ran on for 60 s after a Ctrl-C")
        finally:
            if proc.poll() is None:      # never leave it running
                proc.kill()
                proc.communicate()
        assert proc.returncode == -signal.SIGINT, (proc.returncode, err[-500:])
        raised = [line for line in err.splitlines() if line and not line[0].isspace()
                  and line.split(":")[0].isidentifier()]     # the exceptions' own lines
        assert raised[-1] == "KeyboardInterrupt", err[-500:]
        assert not any(line.startswith("SystemError") for line in raised), err[-500:]


@pytest.mark.parametrize("bad, kind, words", [(-1e-3, ValueError, "no tension"),
                                              (float("nan"), ValueError, "finite"),
                                              (float("inf"), ValueError, "finite"),
                                              ("1e-3", TypeError, "real number"),
                                              (True, TypeError, "real number")])
def test_fixed_pressure_optimisers_refuse_a_pressure_they_cannot_relax_to(bad, kind, words):
    """A negative pressure (the cell would grow without bound), NaN, inf or a non-number is
    refused by both fixed-pressure optimisers, before any step, the atoms unchanged."""
    from ase_granular.optimize import Newton
    atoms = random_packing(16, 0.9, seed=1)
    atoms.calc = GranularCalculator()
    positions, cell = atoms.positions.copy(), atoms.cell.array.copy()
    for optimizer in (FIRE, Newton):
        with pytest.raises(kind, match=words):
            optimizer(atoms, logfile=None, pressure=bad)
        assert (atoms.positions == positions).all() and (atoms.cell.array == cell).all()


def test_relax_monitor_sees_each_unconverged_run_and_changes_nothing(monkeypatch):
    from ase_granular.optimize import relax, relaxation
    monkeypatch.setattr(relaxation, "ADAPT_EVERY", 40)
    start = random_packing(64, 0.9, seed=5)
    plain, watched = start.copy(), start.copy()
    plain.calc, watched.calc = GranularCalculator(), GranularCalculator()
    seen = []

    def monitor(steps):
        seen.append((steps, float(np.linalg.norm(watched.get_forces(), axis=1).max())))

    n_plain = relax(plain, 1e-10)
    n_watched = relax(watched, 1e-10, monitor=monitor)
    assert n_watched == n_plain > 200
    np.testing.assert_array_equal(watched.positions, plain.positions)
    steps = [s for s, _ in seen]
    assert len(steps) == (n_plain - 1) // 40                 # every run of 40 but the last
    assert steps == sorted(set(steps)) and all(0 < s < n_plain for s in steps)
    assert all(f >= 1e-10 for _, f in seen)                  # not converged when it was called
    capped, failed = start.copy(), []
    capped.calc = GranularCalculator()
    with pytest.raises(RuntimeError, match="did not reach"):
        relax(capped, 1e-10, steps=100, monitor=failed.append)
    assert failed == [40, 80, 100]                           # the last one before the error

"""GranularCalculator inside ASE's machinery: optimisers, cell filters, trajectories.

Every relaxed state is checked against the independent brute-force reference
(tests/reference.py), so a converged optimiser is not taken on trust: a stale
neighbour list or a wrong sign would leave a non-zero reference force.
"""
import numpy as np
import pytest
from ase.filters import FrechetCellFilter
from ase.io import Trajectory
from ase.optimize import BFGS, FIRE

from ase_granular import GranularCalculator, random_packing
from reference import brute_force


def _fmax(forces):
    """Largest force norm per disc (ASE's convergence measure)."""
    return float(np.linalg.norm(forces, axis=1).max())


def _check_against_reference(atoms, e_rtol=1e-12, f_atol=1e-13, s_atol=1e-15):
    ref = brute_force(atoms.positions, atoms.cell.array, atoms.arrays["radius"])
    e = atoms.get_potential_energy()
    assert e == pytest.approx(ref["energy"], rel=e_rtol)
    np.testing.assert_allclose(atoms.get_forces(), ref["forces"], rtol=0, atol=f_atol)
    np.testing.assert_allclose(atoms.get_stress(), ref["stress"], rtol=0, atol=s_atol)
    return ref


# --------------------------------------------------------------------- FIRE
def test_fire_relaxes_to_1e_10_downhill():
    """FIRE brings a random packing to fmax 1e-10; the energy never goes up.

    Why two stages.  ``FIRE(downhill_check=True)`` rejects a step when the new
    energy is larger than the last accepted one, comparing two doubles.  Close
    to the minimum the energy change of a step falls below the resolution of
    the total energy (a few ulp of E ~ 0.35, i.e. ~1e-16): rejections then
    happen on round-off (measured: rejected "uphill" steps of exactly 1 and 2
    ulp), each one zeroes the velocity and halves dt, and dt collapses
    (~2e-5): for seed 0 the run stalls at fmax = 9.95e-9 and never reaches
    1e-10 in 20000 steps.  That is a limit of an energy comparison in double
    precision (dE ~ F^2/k < eps E at F ~ sqrt(eps E k) ~ 1e-8), not of the
    calculator.  So the downhill-checked stage goes to fmax 1e-7 (10x above
    the stall), where every comparison is meaningful, and plain FIRE (which
    uses forces only) finishes to 1e-10.  Plain FIRE can overshoot: its
    energies are only checked never to exceed the end of stage 1.
    """
    atoms = random_packing(256, 0.9, seed=3)
    atoms.calc = GranularCalculator()
    e_start = atoms.get_potential_energy()

    # ---- stage 1: downhill-checked FIRE; record each configuration FIRE
    # steps to, and mark those FIRE later rejects as uphill (it then resets
    # the positions to the last accepted configuration).
    records = []   # [energy, accepted]
    rejected_energies = []

    def observe():
        records.append([atoms.get_potential_energy(), True])

    def on_reset(optimizable, r_last, e, e_last):
        # the rejected configuration is the one observed last
        assert e == records[-1][0]
        records[-1][1] = False
        rejected_energies.append((e, e_last))

    opt = FIRE(atoms, logfile=None, downhill_check=True, position_reset_callback=on_reset)
    opt.attach(observe)
    assert opt.run(fmax=1e-7, steps=20000)
    steps1 = opt.nsteps
    accepted = np.array([e for e, ok in records if ok])
    assert len(accepted) > 100 and accepted[-1] < e_start
    # the honest claim: accepted energies never increase (tolerance: round-off
    # of recomputing the energy of the same positions after a list rebuild)
    rises = np.diff(accepted)
    assert rises.max() <= 1e-12 * abs(accepted[-1]), rises.max()
    for e, e_last in rejected_energies:
        assert e > e_last
    e1 = atoms.get_potential_energy()
    assert e1 <= accepted[-1] * (1 + 1e-12)

    # ---- stage 2: plain FIRE to 1e-10
    energies2 = []
    opt2 = FIRE(atoms, logfile=None)
    opt2.attach(lambda: energies2.append(atoms.get_potential_energy()))
    converged = opt2.run(fmax=1e-10, steps=20000)
    assert converged, f"FIRE did not converge: fmax {_fmax(atoms.get_forces())}"
    assert _fmax(atoms.get_forces()) < 1e-10
    energies2 = np.array(energies2)
    assert energies2.max() <= e1 * (1 + 1e-12)
    assert energies2[-1] <= e1
    assert steps1 + opt2.nsteps < 20000

    # the optimiser's minimum is a minimum of the true energy (all images,
    # no list): reference forces are below fmax too
    ref = _check_against_reference(atoms)
    assert _fmax(ref["forces"]) < 1e-10 + 1e-13
    # a jammed packing at phi = 0.9: finite energy and pressure remain
    s = atoms.get_stress()
    assert atoms.get_potential_energy() > 1e-3 and -(s[0] + s[1]) / 2 > 1e-3


# ----------------------------------------------------------- cell filter
@pytest.mark.filterwarnings("ignore:logm result may be inaccurate:RuntimeWarning")
@pytest.mark.parametrize("lz", [1.0, 2.0])
def test_frechet_cell_filter_in_plane_pressure(lz):
    """FrechetCellFilter (xx, yy, xy free) relaxes to the target 2D pressure.

    ASE's ``scalar_pressure`` is energy per volume (V = area * Lz), so a 2D
    pressure P2 (energy per area) is ``scalar_pressure = P2 / Lz``; Lz = 2
    checks that the calculator divides by the volume, not the area.

    Optimiser: BFGS with ``alpha=1.0`` (the initial Hessian guess; ASE's
    default 70 is in eV/A^2 and 70x too stiff for k = 1 discs).  Measured on
    seeds 0-5: 105-225 steps to fmax 1e-10.  With the default alpha BFGS
    needs 450-1250 steps and FIRE ~10^4, and each step costs ~10 ms of
    scipy logm / expm_frechet inside the filter (three gradient evaluations
    per step), so those are too slow for a unit test.  Positions are
    pre-relaxed at fixed cell first (cheap, forces only).
    """
    p2 = 1e-2
    n = 32
    atoms = random_packing(n, 0.88, seed=2, lz=lz)
    atoms.calc = GranularCalculator()
    FIRE(atoms, logfile=None).run(fmax=1e-6, steps=5000)
    s0 = atoms.get_stress()
    area0 = abs(np.linalg.det(atoms.cell.array[:2, :2]))
    # precondition: over-compressed, so the cell must expand to reach p2
    assert -(s0[0] + s0[1]) / 2 * lz > 1.5 * p2

    filt = FrechetCellFilter(atoms, mask=[True, True, False, False, False, True],
                             scalar_pressure=p2 / lz)
    h0 = filt.get_potential_energy()
    fmax = 1e-10
    opt = BFGS(filt, logfile=None, alpha=1.0)
    assert opt.run(fmax=fmax, steps=2000), "BFGS + FrechetCellFilter did not converge"
    assert np.linalg.norm(filt.get_forces(), axis=1).max() < fmax

    cell = atoms.cell.array
    # the cell stays planar, with the third vector untouched (exactly: the
    # masked components of the deformation are zeroed by ASE, and the
    # calculator itself rejects any non-zero z coupling)
    assert np.all(cell[:2, 2] == 0.0)
    np.testing.assert_array_equal(cell[2], [0.0, 0.0, lz])
    area = abs(np.linalg.det(cell[:2, :2]))
    assert atoms.get_volume() == pytest.approx(area * lz, rel=1e-14)
    assert area > 1.005 * area0
    assert filt.get_potential_energy() < h0

    # converged cell gradient <= fmax means, near F = I, |virial| / N <= fmax
    # with virial = -V (sigma + p I): |sigma_2D + p2 I| <~ fmax N / area.  A
    # factor 2 covers the Jacobian of the finite strain (a few %).
    tol2d = 2 * fmax * n / area
    s = atoms.get_stress()
    p_reached = -(s[0] + s[1]) / 2 * lz
    assert abs(p_reached - p2) < tol2d            # ~1.5e-10, i.e. 1.5e-8 relative
    assert abs(s[0] - s[1]) * lz < 2 * tol2d
    assert abs(s[5]) * lz < tol2d
    np.testing.assert_array_equal(s[2:5], 0.0)
    assert _fmax(atoms.get_forces()) < 1.5 * fmax
    # the filter's general (rotated, non-triangular) cell, checked independently
    _check_against_reference(atoms)


# ------------------------------------------------------------ trajectory
def test_trajectory_during_optimisation(tmp_path):
    """Frames written by an optimiser read back with the calculator's values.

    ``ase.io.Trajectory`` stores only ASE's standard per-atom arrays, not
    ``arrays['radius']``: to re-evaluate a frame read back, pass the radii to
    the calculator.
    """
    atoms = random_packing(32, 0.9, seed=1)
    radii = atoms.arrays["radius"].copy()
    atoms.calc = GranularCalculator()
    path = tmp_path / "relax.traj"
    with FIRE(atoms, logfile=None, trajectory=str(path)) as opt:
        assert opt.run(fmax=1e-6, steps=5000)
    e_final = atoms.get_potential_energy()
    f_final = atoms.get_forces()

    with Trajectory(str(path)) as traj:
        frames = list(traj)
    assert len(frames) == opt.nsteps + 1
    last = frames[-1]
    np.testing.assert_array_equal(last.positions, atoms.positions)
    np.testing.assert_array_equal(last.cell.array, atoms.cell.array)
    assert last.get_potential_energy() == e_final
    np.testing.assert_array_equal(last.get_forces(), f_final)
    assert frames[0].get_potential_energy() > 10 * e_final

    # stored values are those of the stored positions (no stale results)
    fresh = GranularCalculator(radii=radii)
    for frame in (frames[0], frames[len(frames) // 2], frames[-1]):
        e_stored = frame.get_potential_energy()
        f_stored = frame.get_forces()
        frame.calc = fresh
        assert frame.get_potential_energy() == pytest.approx(e_stored, rel=1e-12)
        np.testing.assert_allclose(frame.get_forces(), f_stored, rtol=0, atol=1e-12)


def test_trajectory_probe_does_not_add_work(tmp_path):
    """A trajectory's read-only probe must not make the next steps compute more.

    The calculator's contract: an optimiser that asks only for forces never
    pays for stress.  TrajectoryWriter asks ``get_property(p, atoms,
    allow_calculation=False)`` for every property; that is not a request.
    """
    atoms = random_packing(32, 0.9, seed=1)
    atoms.calc = GranularCalculator()
    with FIRE(atoms, logfile=None, trajectory=str(tmp_path / "probe.traj")) as opt:
        opt.run(fmax=1e-12, steps=3)
    assert "stress" not in atoms.calc.results
    assert "stresses" not in atoms.calc.results

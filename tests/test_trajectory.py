"""Trajectories that keep the radii (issue 15, part 4): the package's optimisers write
them, ASE's optimisers get them back with attach_radii."""
import ase.io
import numpy as np
import pytest
from ase.optimize import BFGS

from ase_granular import GranularCalculator, random_packing
from ase_granular.io import attach_radii, read_trajectory
from ase_granular.optimize import Newton
from ase_granular.optimize import FIRE


def packing():
    atoms = random_packing(48, 0.88, seed=6, tilt=0.1)
    atoms.calc = GranularCalculator()
    return atoms


@pytest.mark.parametrize("optimizer", [FIRE, Newton])
@pytest.mark.parametrize("suffix", [".traj", ".extxyz"])
def test_relax_with_a_trajectory_and_read_the_last_frame_back(tmp_path, optimizer, suffix):
    atoms = packing()
    atoms.info["label"] = "mine"
    info_before = dict(atoms.info)
    path = tmp_path / f"relax{suffix}"
    opt = optimizer(atoms, logfile=None, trajectory=str(path))
    assert opt.run(fmax=1e-10, steps=5000)
    assert atoms.info == info_before                     # the user's atoms untouched
    frames = read_trajectory(path)
    assert len(frames) == opt.nsteps + 1                  # the start and every step
    last = frames[-1]
    assert np.array_equal(last.arrays["radius"], atoms.arrays["radius"])
    assert "radius" not in last.info
    assert np.array_equal(last.positions, atoms.positions)
    assert np.array_equal(last.cell.array, atoms.cell.array)
    last.calc = GranularCalculator()      # a fresh list: the sum's order may differ
    assert last.get_potential_energy() == pytest.approx(atoms.get_potential_energy(),
                                                        rel=1e-13)


def test_extxyz_frames_are_plain_extxyz_for_ase(tmp_path):
    atoms = packing()
    path = tmp_path / "relax.extxyz"
    FIRE(atoms, logfile=None, trajectory=str(path)).run(fmax=1e-6, steps=2000)
    last = ase.io.read(path, index=-1)                    # ASE's reader, no helper
    last.calc = GranularCalculator()
    assert last.get_potential_energy() == pytest.approx(atoms.get_potential_energy(),
                                                        rel=1e-13)


def test_a_user_s_own_info_radius_survives_a_traj_write(tmp_path):
    atoms = packing()
    atoms.info["radius"] = "the user's"
    FIRE(atoms, logfile=None, trajectory=str(tmp_path / "r.traj")).run(fmax=1e-4, steps=50)
    assert atoms.info["radius"] == "the user's"


def test_ase_optimisers_with_attach_radii(tmp_path):
    """The recipe for ase.optimize: its .traj frames carry no radii; attach_radii gives
    them the reference packing's."""
    atoms = packing()
    path = tmp_path / "bfgs.traj"
    BFGS(atoms, logfile=None, trajectory=str(path)).run(fmax=1e-3, steps=200)
    frames = ase.io.read(path, index=":")
    assert "radius" not in frames[-1].arrays
    with pytest.raises(ValueError, match="attach_radii"):
        read_trajectory(path)
    attach_radii(frames, atoms)
    last = frames[-1]
    last.calc = GranularCalculator()
    assert last.get_potential_energy() == pytest.approx(atoms.get_potential_energy(),
                                                        rel=1e-12)


def test_attach_radii_refuses_a_mismatch():
    atoms = packing()
    with pytest.raises(ValueError, match="48 discs"):
        attach_radii(atoms, np.ones(47))
    with pytest.raises(ValueError, match="positive"):
        attach_radii(atoms, -np.ones(48))
    bare = atoms.copy()
    del bare.arrays["radius"]
    with pytest.raises(ValueError, match="no arrays"):
        attach_radii(atoms, bare)

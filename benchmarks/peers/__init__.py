"""The peer codes beside the package: LAMMPS and JAX-MD on the harness's own inputs.

Two kinds of file live here:

- the peer scripts, ``lammps_peer.py`` and ``jaxmd_peer.py`` (with
  ``peer_common.py``, numpy only), each run by its own venv's python and
  never importing the package: they read a configuration file (``.npz``)
  that the harness writes, and print one JSON document;
- the studies that run them side by side with the package
  (``python -m benchmarks point_peers``, ``moduli_peers``; ``aqs_peers`` and
  ``min_peers`` sit one folder up), and this module's two helpers,
  :func:`write_config` and :func:`run_peer`.

The venvs (``<venvs>``: any folder outside the repository)::

    python3 -m venv <venvs>/lammps
    <venvs>/lammps/bin/pip install 'lammps[mpi]' numpy
    python3 -m venv <venvs>/jaxmd
    <venvs>/jaxmd/bin/pip install jax-md

and the studies take ``--lammps-python <venvs>/lammps/bin/python``
and ``--jaxmd-python <venvs>/jaxmd/bin/python``; without them the
peers are left out (and ``--smoke`` never runs them).
"""
import json
import os
import subprocess
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SCRIPTS = {"lammps": HERE / "lammps_peer.py", "jaxmd": HERE / "jaxmd_peer.py"}


def write_config(path, atoms, **meta):
    """Write ``atoms`` (discs in the xy-plane, its calculator's k and alpha) for the peers."""
    params = atoms.calc.parameters
    np.savez(path, positions=atoms.positions[:, :2], radii=atoms.arrays["radius"],
             cell=atoms.cell.array, k=float(params["k"]), alpha=float(params["alpha"]),
             meta=json.dumps(meta))
    return Path(path)


def run_peer(python, tool, command, config, *options, ranks=1):
    """Run ``<tool>_peer.py <command> --config <config> <options>`` with ``python``; its JSON.

    ``ranks > 1`` runs it under the venv's ``mpirun -np ranks`` (LAMMPS on MPI).
    The peer's progress (stderr) goes to this process's stderr.  A failed run
    raises ``RuntimeError`` with the command line.
    """
    args = [str(python), str(SCRIPTS[tool]), command, "--config", str(config),
            *map(str, options)]
    if ranks > 1:
        args = [str(Path(python).parent / "mpirun"), "-np", str(ranks)] + args
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)            # the peer's venv alone, never the package
    done = subprocess.run(args, env=env, stdout=subprocess.PIPE, text=True)
    if done.returncode:
        raise RuntimeError(f"peer run failed (status {done.returncode}): {' '.join(args)}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def rotated(methods, round_index):
    """``methods`` rotated by ``round_index`` (each round starts with the next method)."""
    shift = round_index % len(methods)
    return list(methods[shift:]) + list(methods[:shift])


def planar_stress(atoms):
    """The package's stress of ``atoms`` as the peers give it: 2x2, energy per area."""
    from ase_granular.cell import thickness
    s = atoms.get_stress() * thickness(atoms.cell.array)
    return np.array([[s[0], s[5]], [s[5], s[1]]])


def agreement(reference, other):
    """How ``other`` (energy, forces N x 2, stress 2x2) agrees with ``reference``.

    ``energy``: relative difference; ``forces``: max |F_a - F_b| over the
    components (absolute) and over max |F| of the reference; ``stress``: max
    |S_a - S_b| over max |S| of the reference.
    """
    f_ref = np.asarray(reference["forces"])[:, :2]
    f = np.asarray(other["forces"])[:, :2]
    s_ref, s = np.asarray(reference["stress"]), np.asarray(other["stress"])
    df = float(np.max(np.abs(f - f_ref)))
    return {"energy_rel": abs(other["energy"] - reference["energy"]) / abs(reference["energy"]),
            "forces_max_abs": df, "forces_rel": df / float(np.max(np.abs(f_ref))),
            "stress_rel": float(np.max(np.abs(s - s_ref)) / np.max(np.abs(s_ref)))}

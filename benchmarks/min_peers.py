"""Minimisation from random against LAMMPS in one sitting: FIRE, Newton, LAMMPS' FIRE and CG.

    python -m benchmarks min_peers --lammps-python .peer-venvs/peers-lammps/bin/python
    python -m benchmarks min_peers --rounds 1 --sizes 1024      # quicker, no LAMMPS
    python -m benchmarks min_peers --smoke        # N = 64, one round, no LAMMPS

The "minimisation from random" report: the minimisation workflow of the
LAMMPS peer comparison, ``random_packing(N, 0.88,
seed=20251101)`` (the peers' configuration, the same numbers) relaxed at
fixed cell to ``max|F_i| < 1e-12``:

- ``ours FIRE``: the package FIRE with ``fire_parameters`` (the default path);
- ``ours Newton``: ``Newton`` with its defaults,
  which is FIRE finished by Newton (FIRE while a force exceeds 1e-3 of the
  median contact force, then Newton);
- ``LAMMPS fire``, ``LAMMPS cg``: the LAMMPS peer script ``wf_lammps.py min``
  (not in this repository) in a venv with ``lammps[mpi]`` (``--lammps-python``),
  its own wall times from its JSON (at N = 1024 the median of its 3 repeats).

Rounds rotate the order (ours FIRE, ours Newton, LAMMPS).  Printed: a table
per size (wall seconds, median and range over rounds; evaluations; ratios
to LAMMPS' FIRE measured in this run) and each method's final energy per
disc.  ``PreconLBFGS`` with :class:`ase_granular.optimize.ContactPrecon` is
the ``precon`` study's.  Nothing asserts on a time.
"""
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from ase_granular import GranularCalculator, random_packing
from ase_granular.optimize import FIRE, Newton, fire_parameters

from .aqs_peers import peer_lammps
from .study import Study
from .systems import FMAX

SEED, PHI = 20251101, 0.88


def ours(n, method):
    atoms = random_packing(n, PHI, seed=SEED)
    atoms.calc = GranularCalculator()
    t0 = time.perf_counter()
    if method == "ours FIRE":
        opt = FIRE(atoms, logfile=None, **fire_parameters(atoms))
        converged = opt.run(fmax=FMAX, steps=10**7)
        evaluations = int(opt.nsteps) + 1
    else:
        opt = Newton(atoms, logfile=None)
        converged = opt.run(fmax=FMAX, steps=10_000)
        evaluations = opt.n_force_calls
    wall = time.perf_counter() - t0
    assert converged, method
    return {"wall_s": wall, "force_evaluations": evaluations,
            "energy_per_disc": atoms.get_potential_energy() / n}


class MinPeers(Study):
    """The rounds of the module docstring."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--lammps-python", help="python of a venv with LAMMPS (run.sh)")
        parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 16384])
        parser.add_argument("--rounds", type=int, default=2)

    @classmethod
    def smoke(cls, options):
        """N = 64, one round; LAMMPS left out."""
        options.sizes, options.rounds, options.lammps_python = [64], 1, None

    def setup(self):
        o = self.options
        if o.lammps_python and sorted(o.sizes) not in ([1024], [1024, 16384]):
            raise SystemExit("with LAMMPS, --sizes is 1024 or 1024 16384 (what wf_lammps.py "
                             "min runs)")
        ours(64, "ours FIRE")
        ours(64, "ours Newton")                                 # compile, untimed

    def run(self):
        o = self.options
        runs = {(n, m): [] for n in o.sizes for m in ("ours FIRE", "ours Newton")}
        with tempfile.TemporaryDirectory() as folder:
            methods = ["ours FIRE", "ours Newton"]
            if o.lammps_python:
                configs = Path(folder) / "configs"
                configs.mkdir()
                for n in o.sizes:
                    atoms = random_packing(n, PHI, seed=SEED)
                    np.savez(configs / f"random_phi{PHI}_N{n}.npz",
                             positions=atoms.positions[:, :2], radii=atoms.arrays["radius"],
                             cell=atoms.cell.array,
                             meta=json.dumps({"by": "python -m benchmarks min_peers"}))
                    for case in ("LAMMPS fire", "LAMMPS cg"):
                        runs[(n, case)] = []
                methods.append("LAMMPS")
            for r in range(o.rounds):
                order = methods[r % len(methods):] + methods[:r % len(methods)]
                for method in order:
                    if method == "LAMMPS":
                        for run in peer_lammps(o.lammps_python, folder, "min",
                                               quick=o.sizes == [1024]):
                            if run["case"] in ("fire", "cg"):
                                runs[(run["N"], f"LAMMPS {run['case']}")].append(
                                    {"wall_s": run["wall_s"],
                                     "force_evaluations": run["force_evaluations"],
                                     "energy_per_disc": run["energy_per_disc"]})
                    else:
                        for n in o.sizes:
                            runs[(n, method)].append(ours(n, method))
                    self.log(f"round {r + 1}: {method} done")
        return {"sizes": o.sizes, "rounds": o.rounds, "lammps": bool(o.lammps_python),
                "runs": [{"n": n, "method": m, "runs": v} for (n, m), v in runs.items()]}

    def report(self, results):
        lines = [f"Minimisation from random_packing(N, {PHI}, seed={SEED}) to max|F| < "
                 f"{FMAX:g}; {results['rounds']} rounds"]
        for n in results["sizes"]:
            rows = {r["method"]: r["runs"] for r in results["runs"] if r["n"] == n and r["runs"]}
            reference = rows.get("LAMMPS fire")
            ref = statistics.median(x["wall_s"] for x in reference) if reference else None
            lines += ["", f"N = {n}", "", "| method | wall s (median, range) | force "
                      "evaluations | LAMMPS FIRE / method | E/N |", "|---|---:|---:|---:|---:|"]
            for name, runs in rows.items():
                walls = [x["wall_s"] for x in runs]
                med = statistics.median(walls)
                ratio = f"{ref / med:.2f}" if ref else "-"
                lines.append(f"| {name} | {med:.3f} ({min(walls):.3f}-{max(walls):.3f}) | "
                             f"{runs[0]['force_evaluations']:,} | {ratio} | "
                             f"{runs[0]['energy_per_disc']:.10e} |")
        if not results["lammps"]:
            lines.append("\n(LAMMPS left out: pass --lammps-python)")
        return "\n".join(lines)


STUDY = MinPeers

"""Minimisation from random against LAMMPS in one sitting: FIRE, Newton, LAMMPS' FIRE and CG.

    python -m benchmarks min_peers --lammps-python <venvs>/lammps/bin/python
    python -m benchmarks min_peers --rounds 1 --sizes 1024      # quicker, no LAMMPS
    python -m benchmarks min_peers --smoke        # N = 64, one round, no LAMMPS

The "minimisation from random" report: ``random_packing(N, 0.88,
seed=20251101)``, written once to the peers' configuration file (every
method starts from the same numbers), relaxed at fixed cell to
``max|F_i| < 1e-12``:

- ``ours FIRE``: the package FIRE with ``fire_parameters`` (the default path);
- ``ours Newton``: ``Newton`` with its defaults,
  which is FIRE finished by Newton (FIRE while a force exceeds 1e-3 of the
  median contact force, then Newton);
- ``LAMMPS fire``, ``LAMMPS cg``: ``benchmarks/peers/lammps_peer.py min`` in a
  venv with ``lammps[mpi]`` (``--lammps-python``; the venv's commands are in
  that script), FIRE's ``dt`` and ``dtmax`` those of ``fire_parameters``,
  its own wall times (of ``minimize`` alone) from its JSON (at N <= 1024 the
  median of ``--lammps-repeats`` repeats, 3 by default).

Rounds rotate the order (ours FIRE, ours Newton, LAMMPS).  Printed: a table
per size (wall seconds, median and range over rounds; evaluations; ratios
to LAMMPS' FIRE measured in this run) and each method's final energy per
disc.  ``PreconLBFGS`` with :class:`ase_granular.optimize.ContactPrecon` is
the ``precon`` study's.  Nothing asserts on a time.
"""
import statistics
import tempfile
import time
from pathlib import Path

from ase_granular import GranularCalculator, random_packing
from ase_granular.optimize import FIRE, Newton, fire_parameters

from .aqs_peers import fire_options
from .peers import rotated, run_peer, write_config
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
        parser.add_argument("--lammps-python", help="python of a venv with lammps[mpi] "
                                                    "(benchmarks/peers/lammps_peer.py)")
        parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 16384])
        parser.add_argument("--rounds", type=int, default=2)
        parser.add_argument("--lammps-repeats", type=int, default=3,
                            help="LAMMPS runs per round at N <= 1024 (one above)")

    @classmethod
    def smoke(cls, options):
        """N = 64, one round; LAMMPS left out."""
        options.sizes, options.rounds, options.lammps_python = [64], 1, None

    def setup(self):
        ours(64, "ours FIRE")
        ours(64, "ours Newton")                                 # compile, untimed

    def run(self):
        o = self.options
        runs = {(n, m): [] for n in o.sizes for m in ("ours FIRE", "ours Newton")}
        with tempfile.TemporaryDirectory() as folder:
            methods = ["ours FIRE", "ours Newton"]
            configs = {}
            if o.lammps_python:
                for n in o.sizes:
                    atoms = random_packing(n, PHI, seed=SEED)
                    atoms.calc = GranularCalculator()
                    configs[n] = (write_config(Path(folder) / f"random_N{n}.npz", atoms,
                                               by="min_peers"), fire_options(atoms))
                    for case in ("LAMMPS fire", "LAMMPS cg"):
                        runs[(n, case)] = []
                methods.append("LAMMPS")
            for r in range(o.rounds):
                for method in rotated(methods, r):
                    if method == "LAMMPS":
                        for n, (config, fire) in configs.items():
                            repeats = o.lammps_repeats if n <= 1024 else 1
                            answer = run_peer(o.lammps_python, "lammps", "min", config,
                                              "--fmax", FMAX, "--repeats", repeats, *fire)
                            for case, reps in answer["runs"].items():
                                walls = [x["wall_s"] for x in reps]
                                runs[(n, f"LAMMPS {case}")].append(
                                    {"wall_s": statistics.median(walls), "wall_s_all": walls,
                                     "force_evaluations": reps[0]["force_evaluations"],
                                     "energy_per_disc": reps[0]["energy_per_disc"],
                                     "converged": reps[0]["converged"]})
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

"""The package on 1 and 2 threads against LAMMPS on 1 and 2 MPI ranks, in one sitting.

    python -m benchmarks mpi_peers --lammps-python <venvs>/lammps/bin/python
    python -m benchmarks mpi_peers --lammps-python ... --min-sizes 16384 --aqs-steps 10
    python -m benchmarks mpi_peers --smoke          # N = 64, no LAMMPS

The same inputs and tolerance as the ``min_peers`` and ``aqs_peers`` studies
(``max|F_i| < 1e-12``), with the cores as the variable:

- minimisation from random (``random_packing(N, 0.88, seed=20251101)``) at
  fixed cell, at each ``--min-sizes``: the package FIRE (``fire_parameters``)
  with ``threads(1)`` and ``threads(2)``, and LAMMPS' FIRE (its ``dt`` and
  ``dtmax`` the same) on one rank and under ``mpirun -np 2``
  (``benchmarks/peers/lammps_peer.py``, the venv's MPICH);
- AQS: ``--aqs-steps`` steps of 1e-4 from the jammed packing of ``--aqs-size``
  discs (``systems.jammed``: ``random_packing(N, 0.84, seed=7)`` jammed at
  p = 1e-3), every relaxation to 1e-12: ``quasistatic_shear`` (the package
  FIRE) on 1 and 2 threads, LAMMPS' FIRE on 1 and 2 ranks.

LAMMPS' CG is left out here (``min_peers`` and ``aqs_peers`` have it): the
question is what a second core gives each code.  One run of each per
round, the order rotated between rounds; wall seconds of the minimiser alone
(LAMMPS: its ``minimize`` commands, from its JSON).  Nothing asserts on a time.
"""
import statistics
import tempfile
import time
from pathlib import Path

from ase_granular import GranularCalculator, quasistatic_shear, random_packing, threads
from ase_granular.optimize import FIRE, fire_parameters

from .aqs_peers import STRAIN_STEP, fire_options
from .peers import rotated, run_peer, write_config
from .study import Study
from .systems import FMAX, jammed

SEED, PHI = 20251101, 0.88


def ours_min(n, n_threads):
    atoms = random_packing(n, PHI, seed=SEED)
    atoms.calc = GranularCalculator()
    with threads.threads(n_threads, min_discs=0):
        opt = FIRE(atoms, logfile=None, **fire_parameters(atoms))
        t0 = time.perf_counter()
        converged = opt.run(fmax=FMAX, steps=10 ** 8)
        wall = time.perf_counter() - t0
    return {"wall_s": wall, "force_evaluations": int(opt.nsteps) + 1,
            "converged": bool(converged), "builds": int(atoms.calc.neighbour_list.builds)}


def ours_aqs(base, steps, n_threads):
    atoms = base.copy()
    atoms.calc = GranularCalculator()
    with threads.threads(n_threads, min_discs=0):
        t0 = time.perf_counter()
        records = quasistatic_shear(atoms, steps * STRAIN_STEP, STRAIN_STEP, fmax=FMAX,
                                    progress=False)
        wall = time.perf_counter() - t0
    return {"wall_s": wall, "force_evaluations": int(sum(r["force_evaluations"]
                                                         for r in records)),
            "tau": [r["shear_stress"] for r in records]}


class MpiPeers(Study):

    @classmethod
    def arguments(cls, p):
        p.add_argument("--lammps-python", help="python of a venv with lammps[mpi]")
        p.add_argument("--min-sizes", default="16384,65536")
        p.add_argument("--aqs-size", type=int, default=16384)
        p.add_argument("--aqs-steps", type=int, default=50)
        p.add_argument("--rounds", type=int, default=1)

    @classmethod
    def smoke(cls, o):
        o.min_sizes, o.aqs_size, o.aqs_steps, o.rounds, o.lammps_python = "64", 64, 2, 1, None

    def setup(self):
        for n_threads in (1, 2):
            ours_min(64, n_threads)                      # compiled, untimed
        self.base = jammed(self.options.aqs_size)

    def run(self):
        o = self.options
        sizes = [int(s) for s in o.min_sizes.split(",")]
        runs = {}
        methods = ["ours 1 thread", "ours 2 threads"]
        if o.lammps_python:
            methods += ["LAMMPS 1 rank", "LAMMPS 2 ranks"]
        with tempfile.TemporaryDirectory() as folder:
            configs = {}
            for n in sizes:
                atoms = random_packing(n, PHI, seed=SEED)
                atoms.calc = GranularCalculator()
                configs[n] = (write_config(Path(folder) / f"random_N{n}.npz", atoms,
                                           by="mpi_peers"), fire_options(atoms))
            aqs_config = write_config(Path(folder) / "jammed.npz", self.base, by="mpi_peers")
            for r in range(o.rounds):
                for method in rotated(methods, r):
                    cores = int(method.split()[1])
                    for n in sizes:
                        self.log(f"round {r + 1}: min N = {n}, {method}")
                        if method.startswith("ours"):
                            result = ours_min(n, cores)
                        else:
                            config, fire = configs[n]
                            answer = run_peer(o.lammps_python, "lammps", "min", config,
                                              "--fmax", FMAX, "--repeats", 1, "--styles",
                                              "fire", *fire, ranks=cores)
                            run = answer["runs"]["fire"][0]
                            result = {k: run[k] for k in ("wall_s", "force_evaluations",
                                                          "converged", "list_builds")}
                        runs.setdefault(f"min {n}|{method}", []).append(result)
                    self.log(f"round {r + 1}: AQS, {method}")
                    if method.startswith("ours"):
                        result = ours_aqs(self.base, o.aqs_steps, cores)
                    else:
                        answer = run_peer(o.lammps_python, "lammps", "aqs", aqs_config,
                                          "--steps", o.aqs_steps, "--strain-step", STRAIN_STEP,
                                          "--fmax", FMAX, "--styles", "fire",
                                          *fire_options(self.base), ranks=cores)
                        run = answer["runs"]["fire"]
                        result = {k: run[k] for k in ("wall_s", "force_evaluations", "tau")}
                    runs.setdefault(f"aqs {o.aqs_size}|{method}", []).append(result)
        return {"sizes": sizes, "aqs_size": o.aqs_size, "aqs_steps": o.aqs_steps,
                "methods": methods, "runs": runs, "lammps": bool(o.lammps_python)}

    def report(self, r):
        lines = [f"Minimisation from random_packing(N, {PHI}) and {r['aqs_steps']} AQS steps "
                 f"of {STRAIN_STEP:g} at N = {r['aqs_size']}, every relaxation to max|F_i| < "
                 f"{FMAX:g}; wall seconds (median over rounds):", "",
                 "| job | " + " | ".join(r["methods"]) + " | LAMMPS 1 rank / ours 1 thread "
                 "| LAMMPS 2 ranks / ours 2 threads |",
                 "|---|" + "---:|" * (len(r["methods"]) + 2)]
        jobs = [f"min {n}" for n in r["sizes"]] + [f"aqs {r['aqs_size']}"]
        for job in jobs:
            wall = {m: statistics.median(x["wall_s"] for x in r["runs"][f"{job}|{m}"])
                    for m in r["methods"]}
            evals = {m: r["runs"][f"{job}|{m}"][0]["force_evaluations"] for m in r["methods"]}
            cells = [f"{wall[m]:.1f} s ({evals[m]:,} evaluations)" for m in r["methods"]]
            ratios = ["-", "-"]
            if r["lammps"]:
                ratios = [f"{wall['LAMMPS 1 rank'] / wall['ours 1 thread']:.2f}",
                          f"{wall['LAMMPS 2 ranks'] / wall['ours 2 threads']:.2f}"]
            lines.append(f"| {job} | " + " | ".join(cells + ratios) + " |")
        for job in jobs:
            a = statistics.median(x["wall_s"] for x in r["runs"][f"{job}|ours 1 thread"])
            b = statistics.median(x["wall_s"] for x in r["runs"][f"{job}|ours 2 threads"])
            line = f"\n{job}: ours 1 thread / 2 threads {a / b:.2f}"
            if r["lammps"]:
                c = statistics.median(x["wall_s"] for x in r["runs"][f"{job}|LAMMPS 1 rank"])
                d = statistics.median(x["wall_s"] for x in r["runs"][f"{job}|LAMMPS 2 ranks"])
                line += f"; LAMMPS 1 rank / 2 ranks {c / d:.2f}"
            lines.append(line)
        if not r["lammps"]:
            lines.append("\n(LAMMPS left out: pass --lammps-python)")
        return "\n".join(lines)


STUDY = MpiPeers

"""AQS against LAMMPS in one sitting: the package FIRE path, Newton, and LAMMPS' FIRE and CG.

    python -m benchmarks aqs_peers --lammps-python <venvs>/lammps/bin/python
    python -m benchmarks aqs_peers --lammps-python ... --steps 50 --rounds 1    # quicker
    python -m benchmarks aqs_peers --steps 10 --rounds 1                       # no LAMMPS
    python -m benchmarks aqs_peers --smoke         # N = 64, 2 steps, 1 round, no LAMMPS

The AQS target, measured side by side: the whole AQS workflow, one input
for every method: the jammed packing
(``random_packing(1024, 0.84, seed=7)``,
``jam(atoms, 1e-3)``, the package FIRE to ``max|F_i| < 1e-12``, positions
wrapped), sheared in ``--steps`` steps of 1e-4, every relaxation to
``max|F_i| < 1e-12``.

Per round, back to back (the order rotates from round to round, so the shared
machine's load falls on every method alike):

- ``ours FIRE``: ``quasistatic_shear(atoms, ..., fmax=1e-12, progress=False)``
  (the package FIRE, the default);
- ``ours Newton``: the same with ``optimizer=Newton`` (one Newton kept, the
  linear-response predictor each step);
- ``LAMMPS``: ``benchmarks/peers/lammps_peer.py aqs`` in a venv with
  ``lammps[mpi]`` (``--lammps-python``; the venv's commands are in that
  script), which runs LAMMPS' FIRE and then its CG (FIRE's ``dt`` and
  ``dtmax`` those of ``fire_parameters``) on the configuration file
  written here, the same ``--steps``; its own wall times are read from its
  JSON.  Without ``--lammps-python`` LAMMPS is left out (a note says so).

Printed: one table (wall seconds: median and range over the rounds; force
evaluations; ratios to ours FIRE, measured in this run), and how the curves
agree (LAMMPS' with ours FIRE: the first step where they differ by more than
1e-9, and max |dtau| before it), and ours' two: ``max|tau_Newton -
tau_FIRE|`` up to the first stress drop of the FIRE curve, and the steps where the two curves differ by more than 1e-9 (they
land in different minima at an instability).  The JSON keeps it all.
The packing is ``systems.jammed``.  Nothing asserts on a time.
"""
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from ase_granular import GranularCalculator, quasistatic_shear
from ase_granular.optimize import Newton, fire_parameters

from .peers import rotated, run_peer, write_config
from .study import Study
from .systems import FMAX, jammed

STRAIN_STEP = 1e-4


def ours(base, steps, newton):
    atoms = base.copy()
    atoms.calc = GranularCalculator()
    kw = {"optimizer": Newton} if newton else {}
    t0 = time.perf_counter()
    records = quasistatic_shear(atoms, steps * STRAIN_STEP, STRAIN_STEP, fmax=FMAX,
                                progress=False, **kw)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "force_evaluations": int(sum(r["force_evaluations"] for r in records)),
            "tau": [r["shear_stress"] for r in records],
            "methods": [r["method"] for r in records]}


def lammps(python, config, steps, atoms):
    """``lammps_peer.py aqs`` on ``config`` (of ``atoms``): its FIRE and CG runs."""
    answer = run_peer(python, "lammps", "aqs", config, "--steps", steps,
                      "--strain-step", STRAIN_STEP, "--fmax", FMAX, *fire_options(atoms))
    return {case: {"wall_s": run["wall_s"], "force_evaluations": run["force_evaluations"],
                   "tau": run["tau"], "versions": answer["versions"]}
            for case, run in answer["runs"].items()}


def fire_options(atoms):
    """``--fire-dt``, ``--fire-dtmax`` of the LAMMPS peer: ``fire_parameters(atoms)``, as ours."""
    p = fire_parameters(atoms)
    return ["--fire-dt", p["dt"], "--fire-dtmax", p["dtmax"]]


def branch(tau, reference, tolerance=1e-9):
    """``(first step where |tau - reference| > tolerance, max |tau - reference| before it)``."""
    tau, reference = np.asarray(tau), np.asarray(reference)
    apart = np.flatnonzero(np.abs(tau - reference) > tolerance)
    before = apart[0] if len(apart) else len(tau)
    return (int(apart[0]) if len(apart) else None,
            float(np.max(np.abs(tau[:before] - reference[:before]))) if before else None)


def first_drop(tau):
    """The first step whose stress increment is below -0.04 times the median |increment|
    (an elastic step's ``G d(gamma)``), as ``benchmarks/newton.py`` counts drops."""
    d = np.diff(np.asarray(tau))
    drops = np.flatnonzero(d < -0.04 * np.median(np.abs(d)))
    return int(drops[0]) + 1 if len(drops) else None


class AqsPeers(Study):
    """The rounds of the module docstring."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--lammps-python", help="python of a venv with lammps[mpi] "
                                                    "(benchmarks/peers/lammps_peer.py)")
        parser.add_argument("--steps", type=int, default=500, help="strain steps of 1e-4")
        parser.add_argument("--rounds", type=int, default=2)
        parser.add_argument("--n", type=int, default=1024, help="discs")

    @classmethod
    def smoke(cls, options):
        """N = 64, 2 steps, one round; LAMMPS left out."""
        options.n, options.steps, options.rounds, options.lammps_python = 64, 2, 1, None

    def setup(self):
        o = self.options
        self.base = jammed(o.n)
        ours(self.base, 2, False)
        ours(self.base, 2, True)                              # compile, untimed

    def run(self):
        o, base = self.options, self.base
        runs = {"ours FIRE": [], "ours Newton": []}
        with tempfile.TemporaryDirectory() as folder:
            if o.lammps_python:
                config = write_config(Path(folder) / "jammed.npz", base, by="aqs_peers")
                runs.update({"LAMMPS fire": [], "LAMMPS cg": []})
            methods = ["ours FIRE", "ours Newton"] + (["LAMMPS"] if o.lammps_python else [])
            for r in range(o.rounds):
                for method in rotated(methods, r):
                    if method == "LAMMPS":
                        for case, result in lammps(o.lammps_python, config, o.steps,
                                                     base).items():
                            runs[f"LAMMPS {case}"].append(result)
                    else:
                        runs[method].append(ours(base, o.steps, method == "ours Newton"))
                    self.log(f"round {r + 1}: {method} done")
        return {"n": o.n, "steps": o.steps, "rounds": o.rounds,
                "lammps": bool(o.lammps_python), "runs": runs}

    def report(self, results):
        runs = results["runs"]
        fire_wall = statistics.median(x["wall_s"] for x in runs["ours FIRE"])
        lines = [f"AQS, N = {results['n']}, p = 1e-3, {results['steps']} steps of "
                 f"{STRAIN_STEP:g} to max|F| < {FMAX:g}; {results['rounds']} rounds", "",
                 "| method | wall s (median, range) | force evaluations | ours FIRE / method |",
                 "|---|---:|---:|---:|"]
        for name, rows in runs.items():
            walls = [x["wall_s"] for x in rows]
            med = statistics.median(walls)
            lines.append(f"| {name} | {med:.2f} ({min(walls):.2f}-{max(walls):.2f}) | "
                         f"{rows[0]['force_evaluations']:,} | {fire_wall / med:.2f} |")
        tau_f = np.array(runs["ours FIRE"][0]["tau"])
        tau_n = np.array(runs["ours Newton"][0]["tau"])
        drop = first_drop(tau_f)
        upto = drop if drop is not None else len(tau_f)
        apart = np.flatnonzero(np.abs(tau_n - tau_f) > 1e-9).tolist()
        methods_used = runs["ours Newton"][0]["methods"]
        before = apart[0] if apart else len(tau_f)
        lines += ["", f"first stress drop of ours FIRE: step {drop}; max|tau_Newton - "
                  f"tau_FIRE| up to it: {np.max(np.abs(tau_n[:upto] - tau_f[:upto])):.1e}",
                  f"steps where the two differ by > 1e-9: {len(apart)} of {len(tau_f) - 1}; "
                  f"the first is {apart[0] if apart else None} (the two land in different "
                  f"minima there), and before it max|tau_Newton - tau_FIRE| = "
                  f"{np.max(np.abs(tau_n[:before] - tau_f[:before])):.1e} over "
                  f"{int(np.sum(np.diff(tau_f[:before]) < 0))} stress decreases",
                  "Newton's steps by method: "
                  f"{ {m: methods_used.count(m) for m in sorted(set(methods_used))} }"]
        for name in ("LAMMPS fire", "LAMMPS cg"):
            if runs.get(name):
                first, before = branch(runs[name][0]["tau"], tau_f)
                lines.append(f"{name} against ours FIRE: the first step differing by > 1e-9 "
                             f"is {first}; max|dtau| before it "
                             f"{'-' if before is None else f'{before:.1e}'}")
        if not results["lammps"]:
            lines.append("(LAMMPS left out: pass --lammps-python)")
        return "\n".join(lines)


STUDY = AqsPeers

"""AQS against LAMMPS in one sitting: the package FIRE path, Newton, and LAMMPS' FIRE and CG.

    python -m benchmarks aqs_peers --lammps-python .peer-venvs/peers-lammps/bin/python
    python -m benchmarks aqs_peers --lammps-python ... --steps 50 --rounds 1    # quicker
    python -m benchmarks aqs_peers --steps 10 --rounds 1                       # no LAMMPS
    python -m benchmarks aqs_peers --smoke         # N = 64, 2 steps, 1 round, no LAMMPS

The AQS target, measured side by side: the whole AQS workflow of the
LAMMPS peer comparison, on its input: the jammed packing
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
- ``LAMMPS``: the LAMMPS peer script ``wf_lammps.py aqs`` (not in this
  repository) in a venv with ``lammps[mpi]`` (``--lammps-python``), which runs
  LAMMPS' FIRE and then its CG on the same configuration file; its own wall
  times are read from its JSON.  Without ``--lammps-python`` LAMMPS is left
  out (a note says so).

Printed: one table (wall seconds: median and range over the rounds; force
evaluations; ratios to ours FIRE, measured in this run), and how the curves
agree: ``max|tau_Newton - tau_FIRE|`` up to the first stress drop of the FIRE
curve, and the steps where the two curves differ by more than 1e-9 (they
land in different minima at an instability).  The JSON keeps it all.
The packing is ``systems.jammed``.  Nothing asserts on a time.
"""
import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ase_granular import GranularCalculator, quasistatic_shear
from ase_granular.optimize import Newton

from .study import Study
from .systems import FMAX, jammed

PEERS = Path(__file__).resolve().parent.parent.parent / "shared" / "peers" / "workflows"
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


def peer_lammps(python, folder, workflow, quick=False):
    """``wf_lammps.py <workflow>`` (``aqs`` or ``min``) on the configurations in ``folder``
    (``configs/``, as ``wf_ours.py configs`` writes them); its runs, from its JSON."""
    env = dict(os.environ, PEER_OUT=str(folder),
               PYTHONPATH=str(PEERS) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    args = [python, str(PEERS / "wf_lammps.py"), workflow] + (["--quick"] if quick else [])
    subprocess.run(args, env=env, check=True, stdout=subprocess.DEVNULL)
    name = {"aqs": "wf2_aqs_lammps", "min": "wf1_min_lammps"}[workflow]
    with open(Path(folder) / "results" / f"{name}.json") as f:
        return json.load(f)["runs"]


def lammps(python, folder, steps):
    """``wf_lammps.py aqs`` on the configuration in ``folder``; its FIRE and CG runs."""
    runs = peer_lammps(python, folder, "aqs", quick=steps == 50)
    return {run["case"]: {"wall_s": run["wall_s"], "force_evaluations": run["force_evaluations"],
                          "tau": run.get("tau")} for run in runs}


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
        parser.add_argument("--lammps-python", help="python of a venv with LAMMPS (run.sh)")
        parser.add_argument("--steps", type=int, default=500,
                            help="strain steps of 1e-4 (LAMMPS runs 500, or 50 with its "
                                 "--quick)")
        parser.add_argument("--rounds", type=int, default=2)
        parser.add_argument("--n", type=int, default=1024,
                            help="discs (LAMMPS only at the peer workflows' 1024)")

    @classmethod
    def smoke(cls, options):
        """N = 64, 2 steps, one round; LAMMPS left out."""
        options.n, options.steps, options.rounds, options.lammps_python = 64, 2, 1, None

    def setup(self):
        o = self.options
        if o.lammps_python and (o.steps not in (50, 500) or o.n != 1024):
            raise SystemExit("with LAMMPS, --steps is 500 or 50 and --n 1024 (what "
                             "wf_lammps.py aqs runs)")
        self.base = jammed(o.n)    # the peer workflows' AQS start (wf_ours.py configs) at 1024
        ours(self.base, 2, False)
        ours(self.base, 2, True)                              # compile, untimed

    def run(self):
        o, base = self.options, self.base
        runs = {"ours FIRE": [], "ours Newton": []}
        with tempfile.TemporaryDirectory() as folder:
            if o.lammps_python:
                configs = Path(folder) / "configs"
                configs.mkdir()
                np.savez(configs / "jammed_p0.001_N1024.npz", positions=base.positions[:, :2],
                         radii=base.arrays["radius"], cell=base.cell.array,
                         meta=json.dumps({"by": "python -m benchmarks aqs_peers"}))
                runs.update({"LAMMPS fire": [], "LAMMPS cg": []})
            methods = ["ours FIRE", "ours Newton"] + (["LAMMPS"] if o.lammps_python else [])
            for r in range(o.rounds):
                order = methods[r % len(methods):] + methods[:r % len(methods)]
                for method in order:
                    if method == "LAMMPS":
                        for case, result in lammps(o.lammps_python, folder, o.steps).items():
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
        if not results["lammps"]:
            lines.append("(LAMMPS left out: pass --lammps-python)")
        return "\n".join(lines)


STUDY = AqsPeers

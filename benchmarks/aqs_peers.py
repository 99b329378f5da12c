"""AQS against LAMMPS in one sitting: the package FIRE path, Newton, and LAMMPS' FIRE and CG.

    python benchmarks/aqs_peers.py --lammps-python .peer-venvs/peers-lammps/bin/python
    python benchmarks/aqs_peers.py --lammps-python ... --steps 50 --rounds 1    # quicker
    python benchmarks/aqs_peers.py --steps 10 --rounds 1                       # no LAMMPS

Issue 14's AQS target, measured side by side: workflow 2 of the peer
comparison (``../shared/peers/workflows/``): the jammed packing of
``wf_ours.py configs`` (``random_packing(1024, 0.84, seed=7)``,
``jam(atoms, 1e-3)``, the package FIRE to ``max|F_i| < 1e-12``, positions
wrapped), sheared in ``--steps`` steps of 1e-4, every relaxation to
``max|F_i| < 1e-12``.

Per round, back to back (the order rotates from round to round, so the shared
machine's load falls on every method alike):

- ``ours FIRE``: ``quasistatic_shear(atoms, ..., fmax=1e-12, progress=False)``
  (the package FIRE, the default);
- ``ours Newton``: the same with ``optimizer=Newton`` (one Newton kept, the
  linear-response predictor each step);
- ``LAMMPS``: ``wf_lammps.py aqs`` in its own venv (``--lammps-python``,
  see ``../shared/peers/workflows/run.sh`` for the venv), which runs
  LAMMPS' FIRE and then its CG on the same configuration file; its own wall
  times are read from its JSON.  Without ``--lammps-python`` LAMMPS is left
  out (a note says so).

Printed: one table (wall seconds: median and range over the rounds; force
evaluations; ratios to ours FIRE, measured in this run), and how the curves
agree: ``max|tau_Newton - tau_FIRE|`` up to the first stress drop of the FIRE
curve, and the steps where the two curves differ by more than 1e-9 (they
land in different minima at an instability).  ``--json`` keeps it all.
Nothing asserts on a time.
"""
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ase_granular import GranularCalculator, quasistatic_shear  # noqa: E402
from ase_granular.optimize import Newton  # noqa: E402
from newton import jammed  # noqa: E402  (benchmarks/newton.py: the same packing recipe)

PEERS = Path(__file__).resolve().parent.parent.parent / "shared" / "peers" / "workflows"
FMAX = 1e-12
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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--lammps-python", help="python of a venv with LAMMPS (run.sh)")
    parser.add_argument("--steps", type=int, default=500,
                        help="strain steps of 1e-4 (LAMMPS runs 500, or 50 with its --quick)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--n", type=int, default=1024,
                        help="discs (LAMMPS only at the peer workflows' 1024)")
    parser.add_argument("--json", default="benchmarks/results/aqs_peers.json")
    args = parser.parse_args(argv)
    if args.lammps_python and (args.steps not in (50, 500) or args.n != 1024):
        parser.error("with LAMMPS, --steps is 500 or 50 and --n 1024 (what wf_lammps.py aqs "
                     "runs)")
    base = jammed(args.n)      # the peer workflows' AQS start (wf_ours.py configs) at 1024
    ours(base, 2, False)
    ours(base, 2, True)                                   # compile, untimed
    runs = {"ours FIRE": [], "ours Newton": []}
    with tempfile.TemporaryDirectory() as folder:
        if args.lammps_python:
            configs = Path(folder) / "configs"
            configs.mkdir()
            np.savez(configs / "jammed_p0.001_N1024.npz", positions=base.positions[:, :2],
                     radii=base.arrays["radius"], cell=base.cell.array,
                     meta=json.dumps({"by": "benchmarks/aqs_peers.py"}))
            runs.update({"LAMMPS fire": [], "LAMMPS cg": []})
        methods = ["ours FIRE", "ours Newton"] + (["LAMMPS"] if args.lammps_python else [])
        for r in range(args.rounds):
            order = methods[r % len(methods):] + methods[:r % len(methods)]
            for method in order:
                if method == "LAMMPS":
                    for case, result in lammps(args.lammps_python, folder, args.steps).items():
                        runs[f"LAMMPS {case}"].append(result)
                else:
                    runs[method].append(ours(base, args.steps, method == "ours Newton"))
                print(f"round {r + 1}: {method} done", file=sys.stderr, flush=True)
    fire_wall = statistics.median(x["wall_s"] for x in runs["ours FIRE"])
    print(f"\nAQS, N = {args.n}, p = 1e-3, {args.steps} steps of {STRAIN_STEP:g} to max|F| < "
          f"{FMAX:g}; {args.rounds} rounds; {platform.node()}, "
          f"{time.strftime('%Y-%m-%d %H:%M')}, load {os.getloadavg()[0]:.2f}\n")
    print("| method | wall s (median, range) | force evaluations | ours FIRE / method |")
    print("|---|---:|---:|---:|")
    for name, results in runs.items():
        walls = [x["wall_s"] for x in results]
        med = statistics.median(walls)
        print(f"| {name} | {med:.2f} ({min(walls):.2f}-{max(walls):.2f}) | "
              f"{results[0]['force_evaluations']:,} | {fire_wall / med:.2f} |")
    tau_f = np.array(runs["ours FIRE"][0]["tau"])
    tau_n = np.array(runs["ours Newton"][0]["tau"])
    drop = first_drop(tau_f)
    upto = drop if drop is not None else len(tau_f)
    apart = np.flatnonzero(np.abs(tau_n - tau_f) > 1e-9).tolist()
    methods_used = runs["ours Newton"][0]["methods"]
    print(f"\nfirst stress drop of ours FIRE: step {drop}; max|tau_Newton - tau_FIRE| up to it: "
          f"{np.max(np.abs(tau_n[:upto] - tau_f[:upto])):.1e}")
    before = apart[0] if apart else len(tau_f)
    print(f"steps where the two differ by > 1e-9: {len(apart)} of {len(tau_f) - 1}; the first "
          f"is {apart[0] if apart else None} (the two land in different minima there), and "
          f"before it max|tau_Newton - tau_FIRE| = "
          f"{np.max(np.abs(tau_n[:before] - tau_f[:before])):.1e} over "
          f"{int(np.sum(np.diff(tau_f[:before]) < 0))} stress decreases")
    print("Newton's steps by method:",
          {m: methods_used.count(m) for m in sorted(set(methods_used))})
    if not args.lammps_python:
        print("(LAMMPS left out: pass --lammps-python)")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    with open(args.json, "w") as f:
        json.dump({"steps": args.steps, "rounds": args.rounds, "runs": runs}, f)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()

"""Minimisation from random against LAMMPS in one sitting: FIRE, Newton, LAMMPS' FIRE and CG.

    python benchmarks/min_peers.py --lammps-python .peer-venvs/peers-lammps/bin/python
    python benchmarks/min_peers.py --rounds 1 --sizes 1024      # quicker, no LAMMPS

Issue 14's "minimisation from random" report: workflow 1 of the peer
comparison (``../shared/peers/workflows/``), ``random_packing(N, 0.88,
seed=20251101)`` (the peers' configuration, the same numbers) relaxed at
fixed cell to ``max|F_i| < 1e-12``:

- ``ours FIRE``: the package FIRE with ``fire_parameters`` (the default path);
- ``ours Newton``: :class:`ase_granular.optimize.newton.Newton` with its defaults,
  which is FIRE finished by Newton (FIRE while a force exceeds 1e-3 of the
  median contact force, then Newton);
- ``LAMMPS fire``, ``LAMMPS cg``: ``wf_lammps.py min`` in its own venv
  (``--lammps-python``; the venv as in ``../shared/peers/workflows/run.sh``),
  its own wall times from its JSON (at N = 1024 the median of its 3 repeats).

Rounds rotate the order (ours FIRE, ours Newton, LAMMPS).  Printed: a table
per size (wall seconds, median and range over rounds; evaluations; ratios
to LAMMPS' FIRE measured in this run) and each method's final energy per
disc.  ``PreconLBFGS`` with :class:`ase_granular.optimize.precon.ContactPrecon` is
``benchmarks/precon.py``'s.  Nothing asserts on a time.
"""
import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ase_granular import GranularCalculator, random_packing  # noqa: E402
from ase_granular.optimize import Newton  # noqa: E402
from ase_granular.optimize import FIRE, fire_parameters  # noqa: E402
from aqs_peers import peer_lammps  # noqa: E402

FMAX = 1e-12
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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--lammps-python", help="python of a venv with LAMMPS (run.sh)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 16384])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json", default="benchmarks/results/min_peers.json")
    args = parser.parse_args(argv)
    if args.lammps_python and sorted(args.sizes) not in ([1024], [1024, 16384]):
        parser.error("with LAMMPS, --sizes is 1024 or 1024 16384 (what wf_lammps.py min runs)")
    ours(64, "ours FIRE")
    ours(64, "ours Newton")                                 # compile, untimed
    runs = {(n, m): [] for n in args.sizes for m in ("ours FIRE", "ours Newton")}
    with tempfile.TemporaryDirectory() as folder:
        methods = ["ours FIRE", "ours Newton"]
        if args.lammps_python:
            configs = Path(folder) / "configs"
            configs.mkdir()
            for n in args.sizes:
                atoms = random_packing(n, PHI, seed=SEED)
                np.savez(configs / f"random_phi{PHI}_N{n}.npz", positions=atoms.positions[:, :2],
                         radii=atoms.arrays["radius"], cell=atoms.cell.array,
                         meta=json.dumps({"by": "benchmarks/min_peers.py"}))
                for case in ("LAMMPS fire", "LAMMPS cg"):
                    runs[(n, case)] = []
            methods.append("LAMMPS")
        for r in range(args.rounds):
            order = methods[r % len(methods):] + methods[:r % len(methods)]
            for method in order:
                if method == "LAMMPS":
                    for run in peer_lammps(args.lammps_python, folder, "min",
                                           quick=args.sizes == [1024]):
                        if run["case"] in ("fire", "cg"):
                            runs[(run["N"], f"LAMMPS {run['case']}")].append(
                                {"wall_s": run["wall_s"],
                                 "force_evaluations": run["force_evaluations"],
                                 "energy_per_disc": run["energy_per_disc"]})
                else:
                    for n in args.sizes:
                        runs[(n, method)].append(ours(n, method))
                print(f"round {r + 1}: {method} done", file=sys.stderr, flush=True)
    print(f"\nMinimisation from random_packing(N, {PHI}, seed={SEED}) to max|F| < {FMAX:g}; "
          f"{args.rounds} rounds; {time.strftime('%Y-%m-%d %H:%M')}, "
          f"load {os.getloadavg()[0]:.2f}")
    for n in args.sizes:
        reference = runs.get((n, "LAMMPS fire"))
        ref = statistics.median(x["wall_s"] for x in reference) if reference else None
        print(f"\nN = {n}\n\n| method | wall s (median, range) | force evaluations | "
              f"LAMMPS FIRE / method | E/N |\n|---|---:|---:|---:|---:|")
        for (size, name), results in runs.items():
            if size != n or not results:
                continue
            walls = [x["wall_s"] for x in results]
            med = statistics.median(walls)
            ratio = f"{ref / med:.2f}" if ref else "-"
            print(f"| {name} | {med:.3f} ({min(walls):.3f}-{max(walls):.3f}) | "
                  f"{results[0]['force_evaluations']:,} | {ratio} | "
                  f"{results[0]['energy_per_disc']:.10e} |")
    if not args.lammps_python:
        print("\n(LAMMPS left out: pass --lammps-python)")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    with open(args.json, "w") as f:
        json.dump({f"{n} {m}": v for (n, m), v in runs.items()}, f)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()

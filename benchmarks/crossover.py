"""Where Newton overtakes FIRE in quasistatic shear: the crossover over pressure, N and alpha.

    python benchmarks/crossover.py                       # the full grid (about an hour)
    python benchmarks/crossover.py --n 256 --alpha 2 --pressure 1e-3 1e-5 --steps 10
    python benchmarks/crossover.py --json /tmp/crossover.json
    python benchmarks/crossover.py --ftol 1e-4     # quasistatic_shear's default tolerance
    python benchmarks/crossover.py --smoke         # every path once, N = 64 (CI)

For each (N, alpha, p): ``random_packing(N, 0.84, seed)``, ``jam(atoms, p)``
with the package FIRE, FIRE to max|F_i| < 1e-12; then ``--steps`` AQS steps
of ``0.1 delta`` (``delta``: the median overlap over the mean diameter of the
jammed packing, the scale of strain between contact changes) with Newton and
its linear-response predictor and with the package FIRE, each its own chain
(``benchmarks/newton.py``'s ``chain``), every relaxation to max|F_i| < 1e-12,
or with ``--ftol`` to ``ftol p dbar`` (``quasistatic_shear``'s default
``fmax``, ``ftol = 1e-4``; ``shear.default_fmax``).  Reported
per case: ``delta``, the wall time of each chain, FIRE's time over Newton's
(above 1: Newton is faster), force evaluations and factorisations per step,
the stress drops of FIRE's chain (``chain``'s count: a drop of more than
4 % of an elastic step), and the steps on which the two chains stay on one
branch (their shear
stresses within 3e-4 of an elastic step's increment: meaningful at 1e-12,
not at a loose ``ftol``).  ``--rounds``
repeats each chain pair; the ratio's range over the rounds is printed.
Nothing asserts on a time.
"""
import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from compare import git_commit  # noqa: E402
from newton import FMAX, chain, jammed, warm_up  # noqa: E402

from ase_granular.analysis import contact_network  # noqa: E402
from ase_granular.shear import default_fmax  # noqa: E402


def median_overlap(atoms):
    """The median overlap of the contacts over the mean disc diameter."""
    network = contact_network(atoms)
    diameter = 2 * float(np.mean(atoms.get_array("radius")))
    return float(np.median(network.overlap)) / diameter


def case(n, alpha, pressure, seed, steps, rounds, ftol=None):
    t0 = time.perf_counter()
    base = jammed(n, seed, pressure, alpha)
    delta = median_overlap(base)
    strain_step = 0.1 * delta
    fmax = FMAX if ftol is None else default_fmax(base, ftol)
    ratios, runs = [], []
    for _ in range(rounds):
        result = chain(base, steps, strain_step, fmax)
        ratios.append(result["fire"]["wall_s"] / result["newton+predictor"]["wall_s"])
        runs.append(result)
    last = runs[-1]
    return {"n": n, "alpha": alpha, "pressure": pressure, "seed": seed, "delta": delta,
            "strain_step": strain_step, "fmax": fmax, "steps": steps, "ratios": ratios,
            "newton_wall_s": [r["newton+predictor"]["wall_s"] for r in runs],
            "fire_wall_s": [r["fire"]["wall_s"] for r in runs],
            "newton_calls_per_step": statistics.mean(last["newton+predictor"]["force_calls"]),
            "fire_calls_per_step": statistics.mean(last["fire"]["force_calls"]),
            "factorisations_per_step": statistics.mean(
                last["newton+predictor"]["factorisations"]),
            "same_branch_steps": last["same_branch_steps"],
            "fire_stress_drops": len(last["fire_stress_drops_at"]),
            "setup_s": time.perf_counter() - t0}


def row(r):
    ratios = r["ratios"]
    spread = (f"{min(ratios):.2f} to {max(ratios):.2f}" if len(ratios) > 1
              else f"{ratios[0]:.2f}")
    return (f"| {r['n']} | {r['alpha']:g} | {r['pressure']:g} | {r['delta']:.2e} | "
            f"{r['strain_step']:.1e} | {r['fmax']:.1e} | {statistics.median(r['newton_wall_s']):.2f} | "
            f"{statistics.median(r['fire_wall_s']):.2f} | {spread} | "
            f"{r['newton_calls_per_step']:.0f} / {r['fire_calls_per_step']:.0f} | "
            f"{r['factorisations_per_step']:.1f} | {r['fire_stress_drops']} | "
            f"{r['same_branch_steps']} / {r['steps']} |")


HEADER = ("| N | alpha | p | delta | strain step | fmax | Newton s | FIRE s | FIRE / Newton | "
          "evaluations per step, Newton / FIRE | factorisations per step | FIRE's stress drops | "
          "same branch |\n"
          "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--n", type=int, nargs="+", default=[256, 1024, 4096])
    parser.add_argument("--alpha", type=float, nargs="+", default=[2.0, 2.5])
    parser.add_argument("--pressure", type=float, nargs="+", default=[1e-3, 1e-4, 1e-5])
    parser.add_argument("--steps", type=int, default=20, help="AQS steps per chain")
    parser.add_argument("--rounds", type=int, default=2, help="chain pairs per case")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--ftol", type=float, default=None,
                        help="relax to ftol p dbar instead of max|F_i| < 1e-12")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--smoke", action="store_true",
                        help="N = 64, both alphas, p = 1e-3, 2 steps, 1 round, both tolerances")
    args = parser.parse_args(argv)
    if args.smoke:
        args.n, args.pressure, args.steps, args.rounds = [64], [1e-3], 2, 1
    warm_up()
    print(HEADER, flush=True)
    results = []
    for n in args.n:
        for alpha in args.alpha:
            for pressure in args.pressure:
                for ftol in ([None, 1e-4] if args.smoke else [args.ftol]):
                    r = case(n, alpha, pressure, args.seed, args.steps, args.rounds, ftol)
                    results.append(r)
                    print(row(r), flush=True)
    if args.json is not None:
        meta = {"commit": git_commit(ROOT), "machine": platform.platform(),
                "python": platform.python_version(), "cpu_count": os.cpu_count(),
                "load_average_end": os.getloadavg(), "settings": vars(args) | {"json": None}}
        args.json.write_text(json.dumps({"meta": meta, "results": results}, indent=1))


if __name__ == "__main__":
    main()

"""Where Newton overtakes FIRE in quasistatic shear: the crossover over pressure, N and alpha.

    python -m benchmarks crossover                 # the full grid (about an hour)
    python -m benchmarks crossover --n 256 --alpha 2 --pressure 1e-3 1e-5 --steps 10
    python -m benchmarks crossover --json crossover.json
    python -m benchmarks crossover --ftol 1e-4     # quasistatic_shear's default tolerance
    python -m benchmarks crossover --smoke         # every path once, N = 64 (CI)

For each (N, alpha, p): ``random_packing(N, 0.84, seed)``, ``jam(atoms, p)``
with the package FIRE, FIRE to max|F_i| < 1e-12; then ``--steps`` AQS steps
of ``0.1 delta`` (``delta``: the median overlap over the mean diameter of the
jammed packing, the scale of strain between contact changes) with Newton and
its linear-response predictor and with the package FIRE, each its own chain
(the ``newton`` study's ``chain``), every relaxation to max|F_i| < 1e-12,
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
import statistics
import time

import numpy as np

from ase_granular.analysis import contact_network
from ase_granular.shear import default_fmax

from .newton import chain, warm_up
from .study import Study
from .systems import FMAX, jammed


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


class Crossover(Study):
    """The grid of the module docstring; one row per (N, alpha, p, tolerance)."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--n", type=int, nargs="+", default=[256, 1024, 4096])
        parser.add_argument("--alpha", type=float, nargs="+", default=[2.0, 2.5])
        parser.add_argument("--pressure", type=float, nargs="+", default=[1e-3, 1e-4, 1e-5])
        parser.add_argument("--steps", type=int, default=20, help="AQS steps per chain")
        parser.add_argument("--rounds", type=int, default=2, help="chain pairs per case")
        parser.add_argument("--seed", type=int, default=3)
        parser.add_argument("--ftol", type=float, default=None,
                            help="relax to ftol p dbar instead of max|F_i| < 1e-12")

    @classmethod
    def smoke(cls, options):
        """N = 64, both alphas, p = 1e-3, 2 steps, 1 round, both tolerances."""
        options.n, options.pressure, options.steps, options.rounds = [64], [1e-3], 2, 1

    def setup(self):
        warm_up()

    def run(self):
        o = self.options
        results = []
        for n in o.n:
            for alpha in o.alpha:
                for pressure in o.pressure:
                    for ftol in ([None, 1e-4] if o.smoke else [o.ftol]):
                        r = case(n, alpha, pressure, o.seed, o.steps, o.rounds, ftol)
                        results.append(r)
                        self.log(row(r))
        return {"settings": {k: v for k, v in vars(o).items() if k != "json"},
                "cases": results}

    def report(self, results):
        return "\n".join([HEADER] + [row(r) for r in results["cases"]])


STUDY = Crossover

"""ContactPrecon's shift ``mu0``, the cost of a rebuild, and the rebuild rule, from random.

    python -m benchmarks precon_rules                 # N = 1024, seeds 1 and 2
    python -m benchmarks precon_rules --only shift --seeds 1,2,3
    python -m benchmarks precon_rules --smoke         # N = 64, short caps: that it runs

The case of ``benchmarks/precon.py``: ``random_packing(N, 0.88, seed)`` with
``GranularCalculator()`` (harmonic), minimised by ASE's ``PreconLBFGS`` and
``PreconFIRE`` with a ``ContactPrecon`` to max|F_i| < ``--fmax`` (default
1e-8: ``PreconFIRE`` stalls near there, see ``benchmarks/precon.py``), at
most ``--max-steps`` steps.  Three parts (``--only``):

- ``shift``: ``mu0`` over ``--mu0`` (default 0.01, 0.03, 0.1, 0.3, 1), each
  seed, both optimisers: steps and factorisations;
- ``cost``: at the random state of each size of ``--cost-sizes`` (default
  1024 and 16384), one factorisation (``make_precon`` with
  ``reinitialize=True``) against one ``solve``, median of ``--repeats``;
  one core (BLAS pinned to one thread, as ``precon``);
- ``rule``: ``rebuild_fraction`` 0 (any change of the contact set), 0.05 (the
  default) and 0.2, each with ``max_age`` 20 (the default) and ``None``, the
  first seed, both optimisers: steps and factorisations.

Nothing asserts on a time; ``--smoke`` figures mean nothing.
"""
import statistics
import time

import numpy as np

from ase_granular import random_packing
from ase_granular.optimize import ContactPrecon
from ase.optimize.precon import PreconFIRE, PreconLBFGS

from .precon import PHI, CountingCalculator, run_ase
from .study import Study

OPTIMISERS = {"PreconLBFGS": PreconLBFGS, "PreconFIRE": PreconFIRE}
RULES = [(0.0, 20), (0.05, 20), (0.2, 20), (0.0, None), (0.05, None), (0.2, None)]


def start(n, seed):
    atoms = random_packing(n, PHI, seed=seed)
    atoms.calc = CountingCalculator()
    return atoms


def minimise(n, seed, optimiser, precon, fmax, max_steps, budget):
    """One run; returns its outcome, steps, factorisations and solves."""
    atoms = start(n, seed)
    make = lambda a: OPTIMISERS[optimiser](a, precon=precon, logfile=None)  # noqa: E731
    wall, r = run_ase(make, atoms, max_steps, budget, fmax)
    return {"outcome": r["outcome"], "steps": r["steps"], "builds": r["builds"],
            "solves": r["solves"], "wall_s": wall}


def cost(n, seed, repeats):
    atoms = start(n, seed)
    precon = ContactPrecon()
    precon.make_precon(atoms)
    builds, solves = [], []
    f = np.random.default_rng(0).standard_normal(3 * n)
    for _ in range(repeats):
        t0 = time.perf_counter()
        precon.make_precon(atoms, reinitialize=True)
        builds.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        precon.solve(f)
        solves.append(time.perf_counter() - t0)
    b, s = statistics.median(builds), statistics.median(solves)
    return {"build_s": b, "build_range_s": [min(builds), max(builds)], "solve_s": s,
            "solve_range_s": [min(solves), max(solves)], "ratio": b / s}


class PreconRules(Study):

    @classmethod
    def arguments(cls, p):
        p.add_argument("--n", type=int, default=1024)
        p.add_argument("--seeds", default="1,2", help="comma list (default 1,2)")
        p.add_argument("--mu0", default="0.01,0.03,0.1,0.3,1")
        p.add_argument("--cost-sizes", default="1024,16384")
        p.add_argument("--only", default="shift,cost,rule", help="comma list of parts")
        p.add_argument("--fmax", type=float, default=1e-8)
        p.add_argument("--max-steps", type=int, default=8000)
        p.add_argument("--budget", type=float, default=300.0, help="most seconds of a run")
        p.add_argument("--repeats", type=int, default=5, help="of the cost part")

    @classmethod
    def smoke(cls, o):
        o.n, o.seeds, o.mu0, o.cost_sizes = 64, "1", "0.1,1", "64"
        o.max_steps, o.budget, o.repeats = 30, 10.0, 2

    def setup(self):
        o = self.options
        self.seeds = [int(s) for s in o.seeds.split(",")]
        self.parts = o.only.split(",")
        minimise(64, 1, "PreconLBFGS", ContactPrecon(), 1e-4, 20, 60)   # compile, untimed

    def _run(self, seed, optimiser, **kw):
        o = self.options
        r = minimise(o.n, seed, optimiser, ContactPrecon(**kw), o.fmax, o.max_steps, o.budget)
        self.log(f"{optimiser} seed {seed} {kw}: {r}")
        return dict(r, seed=seed, optimiser=optimiser, **kw)

    def run(self):
        o = self.options
        out = {"n": o.n, "fmax": o.fmax, "max_steps": o.max_steps}
        if "shift" in self.parts:
            out["shift"] = [self._run(seed, opt, mu0=float(m)) for m in o.mu0.split(",")
                            for seed in self.seeds for opt in OPTIMISERS]
        if "cost" in self.parts:
            out["cost"] = {n: cost(int(n), self.seeds[0], o.repeats)
                           for n in o.cost_sizes.split(",")}
        if "rule" in self.parts:
            out["rule"] = [self._run(self.seeds[0], opt, rebuild_fraction=f, max_age=a)
                           for f, a in RULES for opt in OPTIMISERS]
        return out

    def report(self, results):
        lines = [f"N = {results['n']}, to max abs(F_i) < {results['fmax']:g}, at most "
                 f"{results['max_steps']} steps"]
        row = ("| {optimiser} | {seed} | {setting} | {outcome} | {steps} | {builds} | "
               "{solves} | {wall_s:.1f} |")
        head = ["| optimiser | seed | setting | outcome | steps | factorisations | solves "
                "| wall s |", "|---|---:|---|---|---:|---:|---:|---:|"]
        if "shift" in results:
            lines += ["", "### The shift mu0", ""] + head + [
                row.format(setting=f"mu0={r['mu0']:g}", **r) for r in results["shift"]]
        if "cost" in results:
            lines += ["", "### A factorisation against a solve (random state, one core)", "",
                      "| N | factorisation ms (range) | solve ms (range) | ratio |",
                      "|---:|---|---|---:|"]
            for n, c in results["cost"].items():
                lines.append(f"| {n} | {1e3 * c['build_s']:.3g} ({1e3 * c['build_range_s'][0]:.3g}"
                             f"-{1e3 * c['build_range_s'][1]:.3g}) | {1e3 * c['solve_s']:.3g} "
                             f"({1e3 * c['solve_range_s'][0]:.3g}-"
                             f"{1e3 * c['solve_range_s'][1]:.3g}) | {c['ratio']:.0f} |")
        if "rule" in results:
            lines += ["", "### The rebuild rule", ""] + head + [
                row.format(setting=f"rebuild_fraction={r['rebuild_fraction']:g}, "
                                   f"max_age={r['max_age']}", **r) for r in results["rule"]]
        return "\n".join(lines)


STUDY = PreconRules

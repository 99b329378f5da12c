"""Robustness of Newton on random scenes: AQS runs and jam runs.

    python -m benchmarks robustness                      # 100 AQS runs, 100 jam runs
    python -m benchmarks robustness --aqs 20 --jam 20    # fewer
    python -m benchmarks robustness --smoke              # 2 + 2, tiny, for CI
    python -m benchmarks robustness --json robust.json

The robustness target: random AQS runs (N = 32 to 256, 200 steps,
pressure log-uniform in 1e-5..1e-1, alpha 2 and 2.5, strain steps of
``1e-3 p**0.5``: the linear range of these packings shrinks with p) with
``quasistatic_shear(optimizer=Newton)`` (the predictor each step), and
``jam(optimizer=Newton)`` runs, all to the force tolerance, must converge
with no NaN and no stall.  Each scene is drawn from its own seed (printed),
so a failure reproduces with ``--only-seed``.  Reported: runs converged,
runs that raised (with the error), NaN seen, Newton's fallbacks to FIRE and
its failures by reason, evaluations and wall time.  Nothing asserts on a
time; a run that does not converge is reported, not hidden.
"""
import math
import time
import traceback

import numpy as np

from ase_granular import GranularCalculator, jam, quasistatic_shear, random_packing
from ase_granular.optimize import Newton

from .study import Study


class Counting(Newton):
    """Newton that adds its counters to a shared tally when a run ends."""

    tally = None

    def run(self, fmax=0.05, steps=100_000):
        before = (self.n_fallbacks, dict(self.failures), self.n_force_calls)
        ok = super().run(fmax=fmax, steps=steps)
        t = Counting.tally
        t["fallbacks"] += self.n_fallbacks - before[0]
        t["force_calls"] += self.n_force_calls - before[2]
        for reason, count in self.failures.items():
            t["failures"][reason] = t["failures"].get(reason, 0) + count - \
                before[1].get(reason, 0)
        return ok


def scene(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(32, 257))
    pressure = float(10.0 ** rng.uniform(-5, -1))
    alpha = float(rng.choice([2.0, 2.5]))
    return n, pressure, alpha


def fresh_tally():
    return {"fallbacks": 0, "force_calls": 0, "failures": {}}


def aqs_run(seed, steps):
    n, pressure, alpha = scene(seed)
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator(alpha=alpha)
    jam(atoms, pressure)
    Counting.tally = fresh_tally()
    t0 = time.perf_counter()
    records = quasistatic_shear(atoms, steps * 1e-3 * pressure ** 0.5, 1e-3 * pressure ** 0.5,
                                optimizer=Counting, progress=False)
    wall = time.perf_counter() - t0
    values = np.array([[r["shear_stress"], r["pressure"], r["energy"]] for r in records])
    return dict(n=n, pressure=pressure, alpha=alpha, steps=len(records) - 1, wall_s=wall,
                nan=bool(not np.all(np.isfinite(values))),
                methods={m: sum(r["method"] == m for r in records)
                         for m in {r["method"] for r in records}},
                **Counting.tally)


def jam_run(seed):
    n, pressure, alpha = scene(seed)
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator(alpha=alpha)
    Counting.tally = fresh_tally()
    t0 = time.perf_counter()
    result = jam(atoms, pressure, optimizer=Counting)
    wall = time.perf_counter() - t0
    finite = all(math.isfinite(result[k]) for k in ("phi", "pressure", "Z"))
    return dict(n=n, pressure=pressure, alpha=alpha, wall_s=wall, nan=not finite,
                phi=result["phi"], iterations=result["iterations"], **Counting.tally)


def attempt(kind, seed, steps):
    try:
        out = aqs_run(seed, steps) if kind == "aqs" else jam_run(seed)
        out.update(seed=seed, ok=True)
    except Exception as error:                # reported, not hidden
        n, pressure, alpha = scene(seed)
        out = dict(seed=seed, ok=False, n=n, pressure=pressure, alpha=alpha,
                   error=f"{type(error).__name__}: {error}",
                   where=traceback.format_exc().splitlines()[-3:])
    return out


def summary(kind, runs):
    ok = [r for r in runs if r["ok"]]
    failures = {}
    for r in ok:
        for reason, count in r["failures"].items():
            failures[reason] = failures.get(reason, 0) + count
    lines = [f"{kind}: {len(ok)}/{len(runs)} converged, NaN in {sum(r['nan'] for r in ok)}, "
             f"FIRE fallbacks {sum(r['fallbacks'] for r in ok)} "
             f"(runs with any: {sum(r['fallbacks'] > 0 for r in ok)}), "
             f"failures by reason {failures}, "
             f"wall {sum(r['wall_s'] for r in ok):.1f} s"]
    for r in runs:
        if not r["ok"]:
            lines.append(f"  seed {r['seed']} (N={r['n']}, p={r['pressure']:.2g}, "
                         f"alpha={r['alpha']}): {r['error']}")
    return "\n".join(lines)


class Robustness(Study):
    """The scenes of the module docstring; every run reported, none hidden."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--aqs", type=int, default=100, help="AQS runs")
        parser.add_argument("--jam", type=int, default=100, help="jam runs")
        parser.add_argument("--steps", type=int, default=200, help="strain steps per AQS run")
        parser.add_argument("--first-seed", type=int, default=1000)
        parser.add_argument("--only-seed", type=int, default=None,
                            help="one scene of each kind")

    @classmethod
    def smoke(cls, options):
        """2 + 2 runs, 5 steps."""
        options.aqs, options.jam, options.steps = 2, 2, 5

    def run(self):
        o = self.options
        seeds = ([o.only_seed] * 2 if o.only_seed is not None else
                 list(range(o.first_seed, o.first_seed + max(o.aqs, o.jam))))
        out = {"aqs": [], "jam": []}
        for kind, count in (("jam", o.jam), ("aqs", o.aqs)):
            for seed in seeds[:count if o.only_seed is None else 1]:
                run = attempt(kind, seed, o.steps)
                out[kind].append(run)
                self.log(f"{kind} seed {seed}: {'ok' if run['ok'] else run['error']}")
        return out

    def report(self, results):
        return "\n".join(summary(kind, results[kind]) for kind in ("jam", "aqs"))


STUDY = Robustness

"""ContactPrecon (ase_granular.optimize.precon) in ASE's PreconLBFGS / PreconFIRE, against the package FIRE.

    python -m benchmarks precon                  # N = 1024 and 16384, 3 interleaved repeats
    python -m benchmarks precon --quick          # N = 1024 only
    python -m benchmarks precon --smoke          # N = 64, one repeat: that it runs (seconds)
    python -m benchmarks precon --json precon.json --repeats 5 --budget 300

The case: minimisation from random,
``random_packing(N, 0.88, seed=20251101)`` with ``GranularCalculator()``
(harmonic), to max|F_i| < 1e-12 as ``atoms.get_forces()`` measures it, by

- ``fire``: the package's compiled FIRE with ``fire_parameters(atoms)``;
- ``lbfgs+contact``: ``PreconLBFGS(atoms, precon=ContactPrecon())``
  (ASE's defaults: Armijo line search);
- ``lbfgs-wolfe+contact``: the same with ``use_armijo=False``;
- ``fire+contact``: ``PreconFIRE(atoms, precon=ContactPrecon())`` (ASE's
  defaults: ``use_armijo=True``);
- ``fire-noarmijo+contact``: the same with ``use_armijo=False``;
- ``lbfgs+exp``: ``PreconLBFGS(atoms, precon='Exp')``, ASE's default
  preconditioner (what ``precon='auto'`` picks from 100 atoms on; named here so
  that N = 64 uses it too), its solver ``'auto'`` (a direct ``spsolve``
  without pyamg).

Every run starts from a fresh copy of the same random state; the repeats are
interleaved (method after method, then again) so that the shared machine's
load falls on all alike.  A run ends when it converges, when the optimiser
raises (ASE's Armijo line search gives up: "Armijo linesearch failed after
reset of Hessian"), after ``--max-steps`` steps or after ``--budget`` seconds
(checked by an observer after each step).  Reported per method: the outcome,
wall time (median and range over the repeats), process CPU time (median:
less sensitive to a loaded machine than the wall time), calculator evaluations (a new
configuration, or a property not yet computed there: energies in the line
searches count; FIRE: its steps + 1), steps, preconditioner builds
(factorisations) and solves, the final and the smallest max|F_i| of the run,
E/N, and, for a run that stopped above 1e-12, why: the energy decrease
``F . P^-1 F / 2`` a step could still make there (P the ContactPrecon at the
final state) against the resolution of the energy,
``eps max|x| (sum_c f_c**2)**(1/2)`` (worst case ``eps max|x| sum_c f_c``,
``f_c`` the contact forces: each overlap carries the rounding of the
positions).  When the first is below the second, an energy comparison cannot
tell a better step from a worse one, and the line searches that accept steps
on energies stall there, whatever the preconditioner (PreconFIRE's Armijo
test sees only ``0.1 dt**2`` of that decrease).  Runs from random land in different minima, so
E/N differs between methods (not an error).  Numba compilation is done
before any timing; nothing asserts on a time.

``--smoke`` runs every method once at N = 64 with small step caps: a check
that the code path runs (``python -m benchmarks --smoke`` runs it), its
figures mean nothing.  BLAS is pinned to one thread (as the suite), before
numpy is imported.

Run time on the shared 2-core machine it was written on: ``--quick`` about 15
minutes (three quarters of it ``lbfgs+exp``, whose ``spsolve`` factorises its
3N x 3N matrix at every step, and ``fire+contact``, which stalls near 1e-8
and runs to ``--max-steps``: leave them out with ``--methods``); N = 16384
about 45 minutes for fire and the three other ContactPrecon methods, plus up
to ``--budget`` per run of the two slow ones.
"""
import contextlib
import io
import logging
import statistics
import time
import warnings

import numpy as np
from ase.optimize.precon import PreconFIRE, PreconLBFGS

from ase_granular import GranularCalculator, random_packing
from ase_granular.analysis import contact_network
from ase_granular.optimize import FIRE, ContactPrecon, fire_parameters

from .study import Study
from .systems import FMAX, largest_force

SEED = 20251101
PHI = 0.88
EPS = float(np.finfo(float).eps)


class CountingCalculator(GranularCalculator):
    """GranularCalculator that counts its evaluations through the ASE interface."""

    evaluations = 0

    def get_property(self, name, atoms=None, allow_calculation=True):
        if atoms is not None and (self.check_state(atoms) or name not in self.results):
            self.evaluations += 1
        return super().get_property(name, atoms, allow_calculation)


class OutOfTime(Exception):
    pass


def start_state(n):
    atoms = random_packing(n, PHI, seed=SEED)
    atoms.calc = CountingCalculator()
    return atoms


# ------------------------------------------------------------------ methods
def ase_lbfgs(precon, **kw):
    return lambda atoms: PreconLBFGS(atoms, precon=precon(), logfile=None, **kw)


def ase_fire(**kw):
    return lambda atoms: PreconFIRE(atoms, precon=ContactPrecon(), logfile=None, **kw)


METHODS = {
    "fire": None,
    "lbfgs+contact": ase_lbfgs(ContactPrecon),
    "lbfgs-wolfe+contact": ase_lbfgs(ContactPrecon, use_armijo=False),
    "fire+contact": ase_fire(),
    "fire-noarmijo+contact": ase_fire(use_armijo=False),
    "lbfgs+exp": ase_lbfgs(lambda: "Exp"),
}


def run_fire(atoms, max_steps, budget):
    opt = FIRE(atoms, logfile=None, **fire_parameters(atoms))
    t0, c0 = time.perf_counter(), time.process_time()
    ok = opt.run(fmax=FMAX, steps=max_steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    fm = largest_force(atoms)
    return wall, {"outcome": "converged" if ok else "out of steps", "cpu_s": cpu,
                  "evaluations": int(opt.nsteps) + 1, "steps": int(opt.nsteps),
                  "builds": 0, "solves": 0, "smallest_max_force": fm}


def run_ase(make, atoms, max_steps, budget, fmax=FMAX):
    """One ASE optimiser run to ``fmax``; ASE's warnings, line-search prints and log records
    are counted, not shown."""
    opt = make(atoms)
    smallest = [np.inf]
    t0 = time.perf_counter()

    def watch():
        smallest[0] = min(smallest[0], largest_force(atoms))
        if time.perf_counter() - t0 > budget:
            raise OutOfTime

    opt.attach(watch)
    records = _Records()
    logger = logging.getLogger("ase.utils.linesearcharmijo")
    logger.addHandler(records)
    propagate, logger.propagate = logger.propagate, False
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        with warnings.catch_warnings(record=True) as caught, \
                contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("always")
            try:
                outcome = "converged" if opt.run(fmax=fmax, steps=max_steps) else \
                    "out of steps"
            except OutOfTime:
                outcome = f"over the {budget:g} s budget"
            except (RuntimeError, ValueError) as error:
                outcome = f"stopped: {type(error).__name__}({error})"
    finally:
        logger.removeHandler(records)
        logger.propagate = propagate
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    precon = opt.precon if isinstance(opt.precon, ContactPrecon) else None
    messages = sorted({str(w.message) for w in caught})
    return wall, {"outcome": outcome, "cpu_s": cpu, "evaluations": atoms.calc.evaluations,
                  "steps": int(opt.nsteps),
                  "builds": precon.n_builds if precon else None,
                  "solves": precon.n_solves if precon else None,
                  "smallest_max_force": float(min(smallest[0], largest_force(atoms))),
                  "warnings": len(caught), "warning_messages": messages,
                  "line_search_log_records": records.count}


class _Records(logging.Handler):
    def __init__(self):
        super().__init__()
        self.count = 0

    def emit(self, record):
        self.count += 1


def why_stopped(atoms):
    """``F . P^-1 F / 2`` (the decrease a preconditioned step could make) against the energy's
    resolution ``eps max|x| (sum_c f_c**2)**(1/2)`` (worst case ``eps max|x| sum_c f_c``;
    the module docstring of ase_granular.optimize.precon, "Near the force floor")."""
    precon = ContactPrecon()
    precon.make_precon(atoms)
    f = atoms.get_forces().reshape(-1)
    scale = EPS * float(np.abs(atoms.positions[:, :2]).max())
    force = contact_network(atoms).force
    return {"step_decrease": float(0.5 * f @ precon.solve(f)),
            "energy_resolution": scale * float(np.sqrt(np.sum(force ** 2))),
            "energy_resolution_worst": scale * float(np.sum(force))}


def run_case(n, methods, repeats, max_steps, budget):
    walls = {name: [] for name in methods}
    cpus = {name: [] for name in methods}
    results = {}
    for _ in range(repeats):
        for name in methods:
            atoms = start_state(n)
            if name == "fire":
                wall, r = run_fire(atoms, max_steps, budget)
            else:
                wall, r = run_ase(METHODS[name], atoms, max_steps, budget)
            walls[name].append(wall)
            cpus[name].append(r.pop("cpu_s"))
            r["final_max_force"] = largest_force(atoms)
            r["energy_per_disc"] = float(atoms.get_potential_energy() / n)
            if r["outcome"] != "converged":
                r.update(why_stopped(atoms))
            results[name] = r          # the last repeat's counts (the runs are deterministic)
    for name, r in results.items():
        w = walls[name]
        r.update(wall_median_s=statistics.median(w), wall_min_s=min(w), wall_max_s=max(w),
                 walls_s=w, cpu_median_s=statistics.median(cpus[name]), cpus_s=cpus[name])
    return results


# ------------------------------------------------------------------ report
def _int(v):
    return "-" if v is None else f"{v:,}"


def table(n, results, repeats):
    fire_wall = results["fire"]["wall_median_s"] if "fire" in results else None
    lines = [f"### Minimisation from random, N = {n}, phi = {PHI}, to max abs(F_i) < {FMAX:g} "
             f"({repeats} interleaved repeat{'s' if repeats > 1 else ''})", "",
             "| method | outcome | wall s (median) | range (s) | CPU s (median) | evaluations | "
             "steps | "
             "precon builds | solves | final max abs(F_i) | smallest | E/N | "
             "FIRE wall / this |",
             "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in results.items():
        ratio = f"{fire_wall / r['wall_median_s']:.3g}" if fire_wall else "-"
        lines.append(
            f"| {name} | {r['outcome']} | {r['wall_median_s']:.3f} | "
            f"{r['wall_min_s']:.3f}-{r['wall_max_s']:.3f} | {r['cpu_median_s']:.3f} | "
            f"{_int(r['evaluations'])} | "
            f"{_int(r['steps'])} | {_int(r['builds'])} | {_int(r['solves'])} | "
            f"{r['final_max_force']:.2e} | {r['smallest_max_force']:.2e} | "
            f"{r['energy_per_disc']:.10e} | {ratio} |")
    notes = [(name, r) for name, r in results.items() if r["outcome"] != "converged"]
    if notes:
        lines += ["", "Stopped above the target.  At the final state, the decrease "
                  "F . P^-1 F / 2 a ContactPrecon step could make, against the energy's "
                  "resolution eps max abs(x) (sum_c f_c^2)^(1/2) (worst case eps max abs(x) "
                  "sum_c f_c):", ""]
        for name, r in notes:
            if r["step_decrease"] < r["energy_resolution"]:
                verdict = "below the resolution: energy differences cannot rank the steps"
            elif r["step_decrease"] < r["energy_resolution_worst"]:
                verdict = "within the worst-case rounding"
            else:
                verdict = "above the rounding"
            lines.append(f"- {name}: {r['outcome']}; F . P^-1 F / 2 = "
                         f"{r['step_decrease']:.1e}, resolution {r['energy_resolution']:.1e} "
                         f"(worst {r['energy_resolution_worst']:.1e}): {verdict}.")
    return "\n".join(lines)


def warm_up():
    """Compile the calculator's and FIRE's numba paths (not timed)."""
    atoms = start_state(64)
    run_fire(atoms, 10**6, np.inf)
    atoms = start_state(64)
    run_ase(METHODS["lbfgs+contact"], atoms, 20, np.inf)


class Precon(Study):
    """The methods of the module docstring, interleaved, at each size."""

    has_quick = True

    @classmethod
    def arguments(cls, p):
        p.add_argument("--sizes", default=None, help="comma list of N (default 1024,16384)")
        p.add_argument("--methods", default=None,
                       help=f"comma list of methods (default all: {','.join(METHODS)})")
        p.add_argument("--repeats", type=int, default=None, help="default 3 (smoke 1)")
        p.add_argument("--max-steps", type=int, default=None,
                       help="most steps of an ASE optimiser run (default 20000, smoke 100)")
        p.add_argument("--budget", type=float, default=None,
                       help="most seconds of an ASE optimiser run (default 600, smoke 10)")

    def setup(self):
        o = self.options
        if o.smoke:
            self.sizes = [64]
        elif o.sizes:
            self.sizes = [int(s) for s in o.sizes.split(",")]
        else:
            self.sizes = [1024] if o.mode == "quick" else [1024, 16384]
        self.methods = o.methods.split(",") if o.methods else list(METHODS)
        unknown = set(self.methods) - set(METHODS)
        if unknown:
            raise SystemExit(f"unknown methods {sorted(unknown)}; choose from {list(METHODS)}")
        self.repeats = o.repeats or (1 if o.smoke else 3)
        self.max_steps = o.max_steps or (100 if o.smoke else 20000)
        self.budget = o.budget or (10.0 if o.smoke else 600.0)
        warm_up()

    def run(self):
        out = {"repeats": self.repeats, "fmax": FMAX, "phi": PHI, "seed": SEED,
               "max_steps": self.max_steps, "budget_s": self.budget,
               "precon": repr(ContactPrecon()), "cases": {}}
        t_start = time.perf_counter()
        for n in self.sizes:
            results = run_case(n, self.methods, self.repeats, self.max_steps, self.budget)
            out["cases"][str(n)] = results
            self.log(table(n, results, self.repeats))
        out["total_s"] = time.perf_counter() - t_start
        return out

    def report(self, results):
        return "\n\n".join([table(int(n), r, results["repeats"])
                             for n, r in results["cases"].items()] +
                            [f"(ContactPrecon defaults: {results['precon']}; total "
                             f"{results['total_s']:.0f} s)"])


STUDY = Precon

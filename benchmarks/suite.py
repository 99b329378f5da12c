"""The suite: per-call, FIRE, memory, skin, accuracy, Hessian and workflow times, one table.

    python -m benchmarks suite --smoke    # every code path once, N <= 256 (well under a minute)
    python -m benchmarks suite --quick    # about a minute: N <= 16384, shorter studies
    python -m benchmarks suite            # full: N up to 1,048,576
    python -m benchmarks suite --max-n 262144 --only percall,fire
    python -m benchmarks suite --report benchmarks/results/suite.json   # re-print, re-plot

Sections (``--only`` takes a comma list of these names):

- ``compile``: Numba first-use time in fresh processes, cold then warm cache;
- ``percall``: per-call time at each N through ASE, direct kernels, the
  numpy + matscipy cached baseline, ASE's default machinery, list rebuilds;
  cached E+F+S at N=16384 and the largest N interleaved (per-disc scaling),
  with each stage of a call timed at both sizes, then all again with the
  discs numbered in spatial order;
  and 1000 energy evaluations of 1024 discs (percall.py);
- ``fire``: FIRE time per step, ours vs ASE's (fire.py);
- ``memory``: peak extra memory per disc of a first E+F+S in a fresh process;
- ``skin``: builds and total time against the skin (skin.py);
- ``accuracy``: speed versus error of list strategies (accuracy.py);
- ``hessian``: Hessian assembly and the moduli solve against one forces +
  stress call, on a relaxed packing of 16384 discs (4096 quick) (hessian.py);
- ``workflows``: time to a result with Newton against the package FIRE: AQS
  steps and chains, jam, the force floor, fixed pressure (the ``newton``
  study, newton.py; the whole AQS and minimisation runs beside LAMMPS: the
  ``aqs_peers`` and ``min_peers`` studies).

All timings are medians of interleaved repetitions inside one process
(timing.py); every compiled path is run once before any timing.  BLAS is
pinned to one thread (``--blas-threads``): on this shared 2-core machine
multithreaded OpenBLAS makes some numpy calls (``np.vdot`` in ASE's FIRE)
wait milliseconds for its worker thread, which would dominate ASE's figures.
Results go to ``benchmarks/results/suite.json`` (``--json``; rewritten after
every section, so an interrupted run keeps what it measured) and PNG plots
beside it.

A section that raises is reported (traceback on stderr, its name under
``errors`` in the JSON and in the report) and the run goes on with the next
one; the exit status is then 1.  ``--smoke`` runs every section's code path
once at tiny sizes (N <= 256, two rounds, short studies, the compile and
memory probes once each on the existing Numba cache), writes to
``benchmarks/results/smoke/`` unless ``--json`` is given, and is a check that
everything runs, not a measurement: its figures mean nothing and nothing in
it asserts on a time.
"""
import json
import os
import sys
import time
import traceback
from pathlib import Path

from . import accuracy, fire, hessian, percall, plots, probes, report, skin, systems
from . import newton as newton_bench
from .study import Study, stamp

SECTIONS = ("compile", "percall", "fire", "memory", "skin", "accuracy", "hessian",
            "workflows")
SKIN_FRACTIONS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.8)


class Settings:
    """Sizes, repetitions and study lengths of a smoke, quick or full run."""

    def __init__(self, quick, max_n, smoke=False):
        self.mode = "smoke" if smoke else "quick" if quick else "full"
        self.quick = quick or smoke
        if smoke:
            self._smoke()
            return
        top = max_n or (16384 if quick else 1048576)
        self.sizes = [n for n in (256, 1024, 4096, 16384, 65536, 262144, 1048576) if n <= top]
        self.rounds = 7 if quick else 15
        self.batch_s = 0.005 if quick else 0.01
        self.memory_n = 65536 if quick else min(top, 1048576)
        self.full_relaxation_sizes = [n for n in (256, 1024, 4096)
                                      if n <= (1024 if quick else 4096) and n <= top]
        self.fire_steps = None            # fire.steps_for(n, quick)
        self.scaling_sizes = (16384, self.sizes[-1]) if self.sizes[-1] > 16384 else None
        self.thousand_n = 1024 if 1024 in self.sizes else None
        self.skin_n = 1024
        self.skin_fractions = SKIN_FRACTIONS
        self.shear_steps = 20 if quick else 200
        self.accuracy = dict(n=256, strain_steps=50 if quick else 200, fire_steps=20,
                             refs=8 if quick else 40)
        self.hessian_n, self.hessian_rounds = (4096, 5) if quick else (16384, 9)
        self.compile_fresh_cache = True
        self._rebuild_rounds = None
        self._fire_rounds = None

    def _smoke(self):
        """Every path once at tiny sizes: a check that it runs, not a measurement."""
        self.sizes = [256]
        self.rounds = 2
        self.batch_s = 0.0005
        self.memory_n = 256
        self.full_relaxation_sizes = [256]
        self.fire_steps = 10
        self.scaling_sizes = (64, 256)
        self.thousand_n = 256
        self.skin_n = 256
        self.skin_fractions = (0.1, 0.5)
        self.shear_steps = 2
        self.accuracy = dict(n=256, strain_steps=3, fire_steps=5, refs=2, max_relax_steps=300)
        self.hessian_n, self.hessian_rounds = 256, 2
        self.compile_fresh_cache = False  # a cold compile alone takes minutes
        self._rebuild_rounds = 2
        self._fire_rounds = 2

    def rebuild_rounds(self, n):
        if self._rebuild_rounds is not None:
            return self._rebuild_rounds
        if self.quick:
            return 5
        return 9 if n <= 65536 else 5

    def fire_rounds(self, n):
        if self._fire_rounds is not None:
            return self._fire_rounds
        return 3 if self.quick or n > 65536 else 7

    def as_dict(self):
        return {k: v for k, v in vars(self).items() if not k.startswith("_")}


def log(message):
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def meta(settings, options):
    """The stamp of the harness, with the suite's settings and the fields its report reads."""
    out = stamp(options)
    out.update(load_average_start=os.getloadavg(), cpu_count=os.cpu_count(),
               git_commit=out["commit"],
               blas_threads=options.blas_threads, settings=settings.as_dict(),
               started=time.strftime("%Y-%m-%d %H:%M:%S"))
    return out


# ------------------------------------------------------------ sections
def run_compile(settings, results):
    results["compile"] = probes.compile_cold_warm(fresh_cache=settings.compile_fresh_cache)


def run_percall(settings, results):
    results["percall"] = {}
    for n in settings.sizes:
        log(f"percall N={n}")
        results["percall"][str(n)] = percall.measure(n, settings.rounds, settings.batch_s,
                                                     settings.rebuild_rounds(n))
    if settings.scaling_sizes:
        small, large = settings.scaling_sizes
        log(f"per-disc scaling, N={small} and N={large} interleaved")
        results["scaling"] = percall.per_disc_scaling(small, large, settings.rounds,
                                                      settings.batch_s)
        log("the same, discs numbered in spatial order")
        results["scaling_spatial"] = percall.per_disc_scaling(
            small, large, settings.rounds, settings.batch_s, spatial_numbering=True)
    if settings.thousand_n:
        log(f"1000 energy evaluations at N={settings.thousand_n}")
        results["thousand_energies"] = percall.thousand_energies(settings.thousand_n,
                                                                 settings.rounds)
        results["thousand_energies"]["n"] = settings.thousand_n


def run_fire(settings, results):
    results["fire"], results["fire_relaxation"] = {}, {}
    for n in settings.sizes:
        log(f"FIRE near a minimum, N={n}")
        results["fire"][str(n)] = fire.near_minimum(n, settings.fire_rounds(n), settings.quick,
                                                    steps=settings.fire_steps)
    for n in settings.full_relaxation_sizes:
        log(f"FIRE full relaxation, N={n}")
        results["fire_relaxation"][str(n)] = fire.full_relaxation(n)


def run_memory(settings, results):
    results["memory"] = {what: probes.peak_memory(settings.memory_n, what,
                                                  warm_first=settings.mode != "smoke")
                         for what in ("ours", "matscipy")}


def run_skin(settings, results):
    results["skin"] = skin.measure(settings.skin_n, settings.skin_fractions,
                                   settings.shear_steps)


def run_accuracy(settings, results):
    results["accuracy"] = accuracy.measure(**settings.accuracy)


def run_hessian(settings, results):
    results["hessian"] = hessian.measure(settings.hessian_n, settings.hessian_rounds)


def run_workflows(settings, results):
    """Time to a result, Newton against FIRE (the ``newton`` study, which also runs alone:
    its tables are printed as they are made)."""
    results["workflows"] = newton_bench.measure(settings.mode, emit=log)


RUNNERS = {"compile": run_compile, "percall": run_percall, "fire": run_fire,
           "memory": run_memory, "skin": run_skin, "accuracy": run_accuracy,
           "hessian": run_hessian, "workflows": run_workflows}


# ------------------------------------------------------------ the study
def save(results, path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=1))
    return path


class Suite(Study):
    """The sections above, in one process, into one table (see the module docstring)."""

    has_quick = True

    @classmethod
    def arguments(cls, p):
        p.add_argument("--max-n", type=int, default=None, help="largest N (default 16384 "
                       "quick, 1048576 full; not with --smoke)")
        p.add_argument("--only", default=None,
                       help=f"comma list of sections to run ({', '.join(SECTIONS)})")
        p.add_argument("--blas-threads", default="1", help="BLAS threads (default 1)")
        p.add_argument("--report", type=Path, default=None,
                       help="print the report of a suite.json, redraw its plots, and exit")

    @classmethod
    def smoke(cls, options):
        if options.max_n is not None:
            raise SystemExit("--max-n does not apply to --smoke (N <= 256)")

    def setup(self):
        o = self.options
        self.save = o.report is None         # a re-printed report writes nothing new
        self.settings = Settings(o.mode == "quick", o.max_n, smoke=o.mode == "smoke")
        self.chosen = SECTIONS if o.only is None else tuple(o.only.split(","))
        unknown = set(self.chosen) - set(SECTIONS)
        if unknown:
            raise SystemExit(f"unknown sections: {sorted(unknown)} (known: "
                             f"{', '.join(SECTIONS)})")

    def run(self):
        if self.options.report is not None:
            results = json.loads(self.options.report.read_text())
            return results.get("results", results)     # a harness file, or an older one
        settings, path = self.settings, self.options.json
        results = {"meta": meta(settings, self.options), "sizes": settings.sizes}
        errors = {}
        t_start = time.perf_counter()
        for name in self.chosen:
            log(f"section {name}")
            t0 = time.perf_counter()
            try:
                if name != "compile":
                    systems.warm_up()       # compiled paths loaded before anything is timed
                RUNNERS[name](settings, results)
            except Exception as error:      # noqa: BLE001 -- reported, and the exit status
                traceback.print_exc()
                errors[name] = f"{type(error).__name__}: {error}"
                results["errors"] = errors
                log(f"section {name} FAILED: {errors[name]}")
            results.setdefault("section_seconds", {})[name] = time.perf_counter() - t0
            results.setdefault("section_load_average", {})[name] = os.getloadavg()
            save(results, path)
        results["targets"] = report.targets(results)
        results["meta"]["total_seconds"] = time.perf_counter() - t_start
        results["meta"]["load_average_end"] = os.getloadavg()
        return results

    def report(self, results):
        folder = (self.options.report or self.options.json).parent
        pngs = plots.write_all(results, folder)
        return report.full_report(results) + "".join(f"\nwrote {p}" for p in pngs)


STUDY = Suite

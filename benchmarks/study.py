"""The one harness of the benchmarks: a :class:`Study`, its stamp, and the command line.

    python -m benchmarks                        # the studies, one line each
    python -m benchmarks <study> [options]      # one study; options: <study> --help
    python -m benchmarks <study> --quick        # shorter (where the study has a quick form)
    python -m benchmarks <study> --smoke        # every path once at tiny sizes
    python -m benchmarks --smoke                # every study at tiny sizes (what CI runs)

A study is a subclass of :class:`Study` in a module of this package, named in
:data:`STUDIES`.  Like a unit test, it overrides a few methods:
:meth:`~Study.arguments` (its options), :meth:`~Study.smoke` (the tiny
sizes of ``--smoke``), :meth:`~Study.setup` (untimed preparation: compiled
paths loaded, systems built), :meth:`~Study.run` (the measurement, which
returns a JSON-able dict) and :meth:`~Study.report` (markdown tables from
that dict, printed).  The harness parses the options, pins BLAS threads when
the study asks, stamps the results (:func:`stamp`: the commit, the machine,
the versions and the load average at the start and the end) and writes them
to ``benchmarks/results/<study>.json`` (``--json`` to change;
``benchmarks/results/`` is git-ignored; ``--smoke`` writes to its
``smoke/`` folder).  A study whose results hold ``errors`` exits with status
1.  Nothing here asserts on a time: ``--smoke`` checks that every path runs,
and its figures mean nothing.
"""
import argparse
import importlib
import json
import os
import platform
import shlex
import subprocess
import sys
import time
import traceback
from datetime import datetime
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: The studies: command-line name -> (module of this package, one line on what it measures).
#: The module is imported only when its study runs (numpy's BLAS threads are set first).
STUDIES = {
    "threads": ("threads", "one packing on every core: the threaded kernels, FIRE and the "
                           "Hessian against one thread"),
    "extended": ("extended", "energy, forces and stress with positions in double-double "
                             "against double"),
    "deep": ("deep", "time to a certified packing and its force balance against p, double "
                     "and double-double, down to 1e-12"),
    "distributions": ("distributions", "the force and gap analysis against a force call with a "
                                       "new list; what the participation ratios cost"),
    "suite": ("suite", "per-call, FIRE, memory, skin, accuracy, Hessian and workflow times "
                       "over N, one table"),
    "newton": ("newton", "Newton against the package FIRE: AQS steps and chains, jam, the "
                         "force floor, fixed pressure"),
    "crossover": ("crossover", "where Newton overtakes FIRE in AQS over N, alpha, p and the "
                               "tolerance"),
    "robustness": ("robustness", "Newton on random AQS and jam scenes: converged, NaN, "
                                 "fallbacks"),
    "compile_ab": ("compile_ab", "the cold compile of a first get_forces() + get_stress(): "
                                 "this tree against another checkout"),
    "assembly": ("assembly", "the Hessian assembly against COO (and 2x2 block) triplets "
                             "through scipy: agreement and time"),
    "certify": ("certify", "the stability certificate against one factorisation; a free-cell "
                           "jam against a fixed-shape one"),
    "fixed_pressure": ("fixed_pressure", "AQS at fixed pressure against fixed volume per "
                                         "step; the cell factor sqrt(N) against N"),
    "moduli_tolerance": ("moduli_tolerance", "the shear modulus of packings moved off their "
                                             "minimum against their residual force"),
    "linalg": ("linalg", "the linear algebra of Newton's step: factorisations, orders, "
                         "preconditioned CG"),
    "precon": ("precon", "ASE's preconditioned optimisers with the package's ContactPrecon "
                         "against FIRE"),
    "precon_rules": ("precon_rules", "ContactPrecon's shift mu0, a factorisation against a "
                                     "solve, and the rebuild rule, from random"),
    "aqs_peers": ("aqs_peers", "the whole AQS run side by side with LAMMPS (needs a LAMMPS "
                               "venv)"),
    "aqs_oracle": ("aqs_oracle", "FIRE and Newton step by step over an AQS run: fallbacks, "
                                 "and the best choice of method per step"),
    "min_peers": ("min_peers", "minimisation from random side by side with LAMMPS (needs a "
                               "LAMMPS venv)"),
    "mpi_peers": ("mpi_peers", "the package on 1 and 2 threads against LAMMPS on 1 and 2 MPI "
                               "ranks: minimisation and AQS (needs a LAMMPS venv)"),
    "point_peers": ("peers.point", "one E+F+S call beside LAMMPS and JAX-MD: agreement and "
                                   "time per call (needs their venvs)"),
    "moduli_peers": ("peers.moduli", "elastic moduli beside JAX-MD's athermal_moduli: "
                                     "agreement and time (needs a JAX-MD venv)"),
}


class Study:
    """One benchmark: override :meth:`run` and :meth:`report`, and what else it needs.

    ``self.options`` is the parsed command line (``argparse.Namespace``) with
    ``mode``: ``"full"``, ``"quick"`` or ``"smoke"``.
    """

    #: whether ``--quick`` means something for this study
    has_quick = False

    def __init__(self, options):
        self.options = options
        self.save = True        # False: the harness writes no results file (a re-print)

    @classmethod
    def arguments(cls, parser):
        """Add the study's own options to ``parser`` (argparse)."""

    @classmethod
    def smoke(cls, options):
        """Set ``options`` to the tiny sizes of ``--smoke`` (every path once)."""

    def setup(self):
        """Untimed preparation before :meth:`run` (compiled paths loaded, systems built)."""

    def run(self):
        """Measure; return a JSON-able dict (``"errors"``: what failed, if anything)."""
        raise NotImplementedError

    def report(self, results):
        """Markdown tables of ``results`` (what :meth:`run` returned), as one string."""
        raise NotImplementedError

    def log(self, message):
        print(f"[{time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------ the stamp
def _git(tree, *args):
    try:
        return subprocess.run(["git", "-C", str(tree), *args], capture_output=True,
                              text=True).stdout.strip()
    except OSError:
        return ""


def git_commit(tree=ROOT):
    """Short commit of ``tree`` (``"unknown"`` outside a checkout)."""
    return _git(tree, "rev-parse", "--short", "HEAD") or "unknown"


def changed_files(tree=ROOT):
    """The tracked files of ``tree`` that differ from its commit: what a stamp must name,
    since the commit alone then does not reproduce the measurement."""
    lines = _git(tree, "status", "--porcelain", "--untracked-files=no").splitlines()
    return [line.split(maxsplit=1)[1] for line in lines if line.strip()]


def commit_text(commit, changed):
    """``commit``, followed by the files the measured tree had changed, if any."""
    if not changed:
        return commit
    shown = ", ".join(changed) if len(changed) <= 6 else f"{len(changed)} files"
    return f"{commit}, with changes to {shown} (not reproducible from the commit alone)"


def versions(names=("ase-granular", "numpy", "scipy", "numba", "ase", "matscipy")):
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def stamp(options=None):
    """Where and when a measurement ran: commit, machine, versions, load, command."""
    import ase_granular
    return {"commit": git_commit(), "changed_files": changed_files(),
            "package": str(Path(ase_granular.__file__).parent),
            "command": "python -m benchmarks " + shlex.join(sys.argv[1:]),
            "date": datetime.now().astimezone().isoformat(timespec="seconds"),
            "platform": platform.platform(), "host": platform.node(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "versions": versions(), "load_average_start": os.getloadavg(),
            "blas_threads": {v: os.environ.get(v) for v in BLAS_VARIABLES},
            "mode": getattr(options, "mode", None)}


def stamp_lines(s):
    """The stamp as markdown lines, for the top of a report."""
    load = ", ".join(f"{x:.2f}" for x in s["load_average_start"])
    end = ", ".join(f"{x:.2f}" for x in s.get("load_average_end", ()))
    commit = commit_text(s["commit"], s.get("changed_files", []))
    return [f"- commit {commit} · {s['host']}, {s['cpu_count']} cores, {s['platform']} · "
            f"Python {s['python']}, numpy {s['versions']['numpy']}, numba "
            f"{s['versions']['numba']}",
            f"- `{s['command']}` ({s['mode']}) · {s['date']} · load average (1, 5, 15 min) "
            f"{load} at the start, {end} at the end"]


# ------------------------------------------------------------------ running
def study_class(name):
    """The Study subclass of ``name`` (its module imported now)."""
    module = importlib.import_module(f".{STUDIES[name][0]}", __package__)
    return module.STUDY


def parser_for(name, cls):
    p = argparse.ArgumentParser(prog=f"python -m benchmarks {name}",
                                description=STUDIES[name][1])
    mode = p.add_mutually_exclusive_group()
    if cls.has_quick:
        mode.add_argument("--quick", action="store_true", help="a shorter run")
    mode.add_argument("--smoke", action="store_true",
                      help="every path once at tiny sizes; the figures mean nothing")
    p.add_argument("--json", type=Path, default=None,
                   help=f"where the results go (default benchmarks/results/{name}.json)")
    cls.arguments(p)
    return p


def pin_blas(threads):
    """Pin BLAS to ``threads`` (before numpy is imported; a warning after)."""
    if threads is None:
        return
    if "numpy" in sys.modules:
        print(f"note: numpy was imported before BLAS could be pinned to {threads} thread(s)",
              file=sys.stderr)
    for variable in BLAS_VARIABLES:
        os.environ[variable] = str(threads)


def run_study(name, argv, smoke=False):
    """Run study ``name`` with the options ``argv``; return its exit status."""
    cls = study_class(name)
    options = parser_for(name, cls).parse_args(argv)
    options.smoke = options.smoke or smoke
    options.mode = "smoke" if options.smoke else \
        "quick" if getattr(options, "quick", False) else "full"
    if options.smoke:
        cls.smoke(options)
    path = options.json = options.json or \
        (RESULTS / "smoke" if options.smoke else RESULTS) / f"{name}.json"
    start = stamp(options)
    t0 = time.perf_counter()
    study = cls(options)
    study.setup()
    results = study.run()
    start.update(load_average_end=os.getloadavg(), seconds=time.perf_counter() - t0)
    if study.save:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"stamp": start, "results": results}, indent=1,
                                   default=str) + "\n")
    print("\n".join(stamp_lines(start)) + "\n\n" + study.report(results) + "\n", flush=True)
    if study.save:
        print(f"wrote {path}", file=sys.stderr)
    return 1 if results.get("errors") else 0


def run_all_smoke(names=None):
    """Every study with ``--smoke``, one after the other; a failure does not stop the rest."""
    failed = []
    for name in names or STUDIES:
        print(f"== {name} --smoke", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            status = run_study(name, [], smoke=True)
        except Exception:          # noqa: BLE001 -- reported, and the exit status
            traceback.print_exc()
            status = 1
        print(f"== {name}: {'ok' if status == 0 else 'FAILED'} in "
              f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        if status:
            failed.append(name)
    if failed:
        print(f"smoke runs failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


def listing():
    width = max(map(len, STUDIES))
    return "\n".join([__doc__.split("\n\n")[1], ""] +
                     [f"  {name:{width}}  {summary}" for name, (_, summary) in STUDIES.items()])


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(listing())
        return 0
    if argv[0] == "--smoke":
        unknown = [a for a in argv[1:] if a not in STUDIES]
        if unknown:
            print(f"unknown studies {unknown}; known: {', '.join(STUDIES)}", file=sys.stderr)
            return 2
        pin_blas(1)
        return run_all_smoke(argv[1:] or None)
    name, rest = argv[0], argv[1:]
    if name not in STUDIES:
        print(f"unknown study {name!r}\n\n{listing()}", file=sys.stderr)
        return 2
    # BLAS: the study's own pin (its module names it) or --blas-threads, before numpy
    blas = next((a.split("=", 1)[1] for a in rest if a.startswith("--blas-threads=")), None)
    if blas is None and "--blas-threads" in rest[:-1]:
        blas = rest[rest.index("--blas-threads") + 1]
    pin_blas(blas or BLAS_PINNED.get(name))
    return run_study(name, rest)


#: studies that pin BLAS by default (their ``--blas-threads``), read before numpy is imported
BLAS_PINNED = {"suite": "1", "precon": "1", "precon_rules": "1", "linalg": "1"}

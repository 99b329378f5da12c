"""Before/after speed and answers of two ase-granular source trees, interleaved, in one sitting.

    python -m benchmarks.compare --old <old tree> --new <new tree> --rounds 5 [--quick]
    python -m benchmarks.compare --old <old tree> --new <new tree> --same-answers [--quick]

A tool of its own, not a study of ``python -m benchmarks``: a study measures
the tree it is imported from, in its own process; this measures two trees,
each in processes of its own, and its measuring side (``compare_worker.py``)
imports nothing from the benchmarks, which the old tree may not have.

Prints two markdown tables (case | old | new | new/old; see the statistics
below) with the machine, the date, the load, the exact command and the git
commit of each tree, ready to paste into the docs, and writes the same
results to ``benchmarks/results/compare.json`` (``--json`` to change;
``benchmarks/results/`` is git-ignored).  ``--same-answers`` times nothing
and prints instead whether the two trees compute the same figures (below).

Cases (public API only, the same in both trees; the measuring code is
``compare_worker.py``, whose docstring gives each case's recipe):

1. ``atoms.get_forces(); atoms.get_stress()`` at N = 1024 (cached neighbour
   list): before each call (untimed) the positions are set to one of 8 sets
   within ~1e-4 mean diameters of a relaxed packing; median us per call.
2. One FIRE step near a minimum, N = 1024: a fresh
   ``ase_granular.optimize.FIRE(atoms, logfile=None, **fire_parameters(atoms))``
   from the relaxed packing, ``run(fmax=1e-14, steps=300)``; us per step
   (time / ``opt.nsteps``, checked to be 300), median over runs.
3. ``atoms.calc.get_hessian(atoms)`` at N = 16384; median ms per call.
4. ``<tree>/examples/shear.py --no-progress --out <tmp>`` as a subprocess
   (``--max-strain 0.05`` with ``--quick``); wall seconds.
5. Neighbour-list build at N = 16384: a fresh ``GranularCalculator()`` then
   ``atoms.get_forces()`` (5a, build + one evaluation), a cached
   ``get_forces()`` after a tiny move (5b), and their difference (5, the
   rebuild estimate); ms.
6. ``ase_granular.elastic_constants(atoms)`` at N = 1024 (jammed at
   p = 1e-3); ms per call.
7. Newton near jamming: the N = 1024 packing jammed at p = 1e-5 after one
   simple-shear step of 1e-6, Newton from the affine state to
   max|F_i| < 1e-12; s per relaxation.
8. 20 AQS steps of 1e-4 (``ase_granular.quasistatic_shear``, fmax 1e-12)
   from the N = 1024 packing jammed at p = 1e-3, with the package FIRE (8a)
   and with Newton (8b); s for the 20 steps.
9. A 16-task serial sweep: ``run_sweep(Sweep("shear", {"seed": [0..15]},
   {"n": 64}), <fresh folder>, client="serial")``; s.

``Newton`` is taken from ``ase_granular.optimize`` where it is there, else
from ``ase_granular.newton``; ``Sweep`` and ``run_sweep`` from
``ase_granular.sweep``, else ``ase_granular.ensemble`` (the redesign moves
them); the JSON names the paths each tree used.

Systems: ``random_packing(n, 0.9, tilt=0.1, seed=1)`` relaxed with FIRE
(N = 1024 to fmax 1e-6, N = 16384 to fmax 1e-3), and the packings of
``benchmarks.systems.jammed`` (N = 1024: seed 7 at p = 1e-3, seed 3
at p = 1e-5).  They are made once per sitting by the *old* tree and saved
(positions, cell, radii), so both trees time exactly the same
configurations, whatever the new tree's FIRE or ``jam`` does.

Same answers (``--same-answers``): each tree computes, from the same saved
packings, the 20-step AQS curves of case 8 with both optimisers, every field
and property of ``elastic_constants``' result (case 6's packing) and the
records of case 9's sweep; the table gives the largest absolute difference
and passes it against a tolerance: the shear stress and strain of each
curve through its first stress drop (a step against the loading of more than
4 % of a median step; the whole curve if none) to 1e-12, the moduli to 1e-10,
and the sweep records identical once their time fields (``seconds``) are
removed (the packings compared by the hash of their files).  Exit status 1
when a check fails.

Method: every measurement runs in a fresh subprocess with ``PYTHONPATH=<tree>``
(``compare_worker.py <case>``, JSON on stdout); the worker checks that
``ase_granular`` was imported from ``<tree>`` and fails otherwise (the
warm-up worker prints ``ase_granular.__file__`` to stderr).  Each tree is
warmed once before timing (numba compiles into the tree's ``__pycache__``,
and ``shear.py`` runs once untimed); each worker also makes untimed warm-up
calls before its timed ones (on a 64-disc packing for cases 7 and 8).
Rounds interleave the trees: for every round and every case the old and the
new worker run back to back, and which goes first alternates from round to
round.  Only one benchmark process runs at a time.  Within a round a worker
times its calls in batches until it has at least a number of calls and at
least 2 s of timed calls (1 s with ``--quick``; half that for 5b), so that
its calls spread over a few seconds.

Each round gives two figures per case and tree: the median over all of the
round's calls (the first table), and the least batch median (the second
table).  The second resists the slow phases of a shared machine (on the
2-core VM this was written on, the same code ran 1.6x slower for stretches
of 0.1 to 1.5 s, by no doing of the process).  Each table gives, per tree, the
median and [min, max] over rounds of the per-round figures, and the median
and [min, max] of the per-round ratios new/old.  A worker that fails (e.g. a
tree mid-refactor) is reported and its cells show ``error``; the exit status
is then 1, as when a tree's sources change during the run.
"""
import argparse
import hashlib
import json
import math
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from .study import changed_files, commit_text, git_commit

WORKER = Path(__file__).resolve().parent / "compare_worker.py"
WORKER_TIMEOUT_S = 3600

# (key, table label); the order of the table
METRICS = [
    ("forces_stress_us", "1. get_forces + get_stress, N=1024, cached list (us/call)"),
    ("fire_step_us", "2. FIRE step near a minimum, N=1024 (us/step)"),
    ("hessian_ms", "3. get_hessian, N=16384 (ms/call)"),
    ("shear_s", "4. examples/shear.py (s, wall)"),
    ("fresh_forces_ms", "5a. fresh GranularCalculator + get_forces, N=16384 (ms)"),
    ("cached_forces_ms", "5b. cached get_forces after a tiny move, N=16384 (ms)"),
    ("rebuild_ms", "5. list rebuild estimate, 5a - 5b (ms)"),
    ("elastic_ms", "6. elastic_constants, N=1024, p=1e-3 (ms/call)"),
    ("newton_s", "7. Newton relaxation near jamming, N=1024, p=1e-5 (s)"),
    ("aqs_fire_s", "8a. 20 AQS steps, FIRE, N=1024, p=1e-3 (s)"),
    ("aqs_newton_s", "8b. 20 AQS steps, Newton, N=1024, p=1e-3 (s)"),
    ("sweep_s", "9. 16-task serial sweep, shear, n=64 (s)"),
]
# cases in the order each round runs them; "shear" runs in the parent
CASES = ["forces", "fire", "hessian", "shear", "rebuild", "elastic", "newton", "aqs_fire",
         "aqs_newton", "sweep"]
# a round's figure: the median over all its calls, or its least batch median
STATS = {"median": "", "best": "_best"}
STAT_TITLES = {
    "median": "Per round: the median over all of the round's calls.",
    "best": "Per round: the least median of a batch of calls (~100 calls of case 1, one FIRE "
            "run of 300 steps, 2 Hessians, 1 build, 10 cached calls, 5 moduli, 5 Newton "
            "relaxations, one AQS run or sweep; case 4 as above), less sensitive to other "
            "load on the machine.",
}
# --same-answers: the tolerances (absolute); None: identical
AQS_TOLERANCE, ELASTIC_TOLERANCE = 1e-12, 1e-10
DROP_FRACTION = 0.04        # a stress drop: against the loading by 4 % of a median step


# ====================================================================== parent

class WorkerError(RuntimeError):
    pass


def tree_env(tree):
    """The environment of a subprocess that must import ase_granular from ``tree``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)       # before site-packages and the editable install
    env["MPLBACKEND"] = "Agg"
    return env


def run_worker(tree, case, args, scratch, show_stderr=False):
    """Run ``compare_worker.py case`` under ``tree``; return its JSON result."""
    cmd = [sys.executable, str(WORKER), case, "--tree", str(tree), "--data", str(scratch)] + \
        (["--quick"] if args.quick else [])
    proc = subprocess.run(cmd, env=tree_env(tree), cwd=scratch, text=True,
                          stdout=subprocess.PIPE, stderr=None if show_stderr else subprocess.PIPE,
                          timeout=WORKER_TIMEOUT_S)
    if proc.returncode != 0:
        raise WorkerError(f"worker {case} under {tree} failed ({proc.returncode}):\n"
                          f"{(proc.stderr or '(its stderr is above)')[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_shear(tree, args, scratch):
    """Case 4: wall time of ``<tree>/examples/shear.py`` in a subprocess."""
    out = Path(tempfile.mkdtemp(prefix="shear-", dir=scratch))
    cmd = [sys.executable, str(Path(tree) / "examples" / "shear.py"), "--no-progress",
           "--out", str(out)] + (["--max-strain", "0.05"] if args.quick else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=tree_env(tree), cwd=scratch, text=True,
                          capture_output=True, timeout=WORKER_TIMEOUT_S)
    elapsed = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    if proc.returncode != 0:
        raise WorkerError(f"shear.py under {tree} failed ({proc.returncode}):\n"
                          f"{proc.stderr[-3000:]}")
    return {"shear_s": elapsed}


def measure(tree, case, args, scratch):
    if case == "shear":
        return run_shear(tree, args, scratch)
    return run_worker(tree, case, args, scratch)


def source_hash(tree):
    """Hash of the tree's package and shear example sources (to notice edits mid-run)."""
    h = hashlib.sha256()
    files = sorted((Path(tree) / "ase_granular").rglob("*.py")) + \
        [Path(tree) / "examples" / "shear.py"]
    for f in files:
        if f.is_file():
            h.update(str(f.relative_to(tree)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def machine_info(args, trees):
    import ase
    import numba
    return {
        "command": "python -m benchmarks.compare " + shlex.join(sys.argv[1:]),
        "date": datetime.now().astimezone().isoformat(timespec="seconds"),
        "host": platform.node(), "nproc": len(os.sched_getaffinity(0)),   # uname -n, nproc
        "python": platform.python_version(), "numpy": np.__version__,
        "numba": numba.__version__, "ase": ase.__version__,
        "rounds": args.rounds, "quick": args.quick, "same_answers": args.same_answers,
        "load_average_start": os.getloadavg(),
        "trees": {label: {"path": str(tree), "commit": commit_text(git_commit(tree), changed_files(tree)),
                          "source_hash": source_hash(tree)}
                  for label, tree in trees.items()},
    }


def log(message):
    print(message, file=sys.stderr, flush=True)


def warm_up(trees, args, scratch):
    """Numba caches and imports of each tree, then the shared relaxed systems (old tree)."""
    for label, tree in trees.items():
        log(f"warming {label} ({tree}) ...")
        run_worker(tree, "warm", args, scratch, show_stderr=True)
        if not args.same_answers:
            run_shear(tree, args, scratch)
    log("relaxing the systems with the old tree ...")
    run_worker(trees["old"], "prepare", args, scratch, show_stderr=True)


def record(values, label, r, result):
    """Store a worker's figures for round ``r`` (a figure without ``_best`` is its own best)."""
    for stat, suffix in STATS.items():
        for key, _ in METRICS:
            value = result.get(key + suffix, result.get(key))
            if value is not None:
                values[stat][label][key][r] = value


def run_rounds(trees, args, scratch):
    """``{stat: {label: {metric: [value per round or None]}}}``, plus the errors met."""
    values = {stat: {label: {key: [None] * args.rounds for key, _ in METRICS} for label in trees}
              for stat in STATS}
    errors = []
    for r in range(args.rounds):
        order = ["old", "new"] if r % 2 == 0 else ["new", "old"]
        for case in CASES:
            for label in order:
                try:
                    result = measure(trees[label], case, args, scratch)
                except (WorkerError, subprocess.TimeoutExpired) as exc:
                    errors.append(f"round {r + 1}, {case}, {label}: {exc}")
                    log(f"round {r + 1}/{args.rounds} {case:8s} {label}: FAILED")
                    continue
                record(values, label, r, result)
                shown = {k: round(v, 3) for k, v in result.items()
                         if k.removesuffix("_best") in dict(METRICS)}
                log(f"round {r + 1}/{args.rounds} {case:8s} {label}: {shown}")
    return values, errors


def spread(xs):
    """Median, min and max of the values that exist (None if none)."""
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs)}


def summarise(values):
    """Per metric: old and new over rounds, and the per-round ratios new/old."""
    table = {}
    for key, _ in METRICS:
        old, new = values["old"][key], values["new"][key]
        ratios = [n / o for o, n in zip(old, new) if o is not None and n is not None and o != 0]
        table[key] = {"old": spread(old), "new": spread(new), "ratio": spread(ratios),
                      "old_rounds": old, "new_rounds": new, "ratio_rounds": ratios}
    return table


def fmt(x, ratio=False):
    if ratio:
        return f"{x:.3f}"
    a = abs(x)
    return f"{x:.0f}" if a >= 100 else f"{x:.1f}" if a >= 10 else f"{x:.2f}" if a >= 1 else f"{x:.3g}"


def cell(s, ratio=False):
    if s is None:
        return "error"
    return f"{fmt(s['median'], ratio)} [{fmt(s['min'], ratio)}, {fmt(s['max'], ratio)}]"


def header(info):
    trees = info["trees"]
    return [
        f"- command: `{info['command']}`",
        f"- date: {info['date']}; host: {info['host']}; nproc: {info['nproc']}; "
        f"Python {info['python']}, numpy {info['numpy']}, numba {info['numba']}, ase {info['ase']}",
        f"- old: `{trees['old']['path']}` at {trees['old']['commit']}",
        f"- new: `{trees['new']['path']}` at {trees['new']['commit']}",
        "- load average (1, 5, 15 min) at the start: "
        f"{', '.join(f'{x:.2f}' for x in info['load_average_start'])}; at the end: "
        f"{', '.join(f'{x:.2f}' for x in info.get('load_average_end', ()))}",
    ] + ([] if info["same_answers"] else [
        f"- {info['rounds']} interleaved rounds{' (--quick)' if info['quick'] else ''}; "
        "each cell: median [min, max] over rounds; new/old: the per-round ratios"])


def markdown_table(table):
    lines = ["| case | old | new | new/old |", "|---|---|---|---|"]
    for key, label in METRICS:
        row = table[key]
        lines.append(f"| {label} | {cell(row['old'])} | {cell(row['new'])} | "
                     f"{cell(row['ratio'], ratio=True)} |")
    return lines


def markdown(info, tables):
    lines = header(info)
    for stat, title in STAT_TITLES.items():
        lines += ["", title, ""] + markdown_table(tables[stat])
    return "\n".join(lines)


# ------------------------------------------------------------------ same answers
def leaves(value, path=""):
    """``{path: leaf}`` of nested dicts and lists (a path like ``aqs/3/shear_stress``)."""
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in leaves(item, f"{path}/{key}").items()}
    if isinstance(value, list):
        return {k: v for i, item in enumerate(value) for k, v in leaves(item, f"{path}/{i}").items()}
    return {path or "/": value}


def difference(a, b):
    """``|a - b|`` of two numbers (NaN against NaN: 0); 0 or inf for anything else."""
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers):
        if math.isnan(a) or math.isnan(b):
            return 0.0 if math.isnan(a) and math.isnan(b) else math.inf
        return abs(float(a) - float(b))
    return 0.0 if a == b and type(a) is type(b) else math.inf


def compare_values(old, new, tolerance):
    """Largest difference, where, and how many leaves differ by more than ``tolerance``
    (a leaf on one side only counts, with an infinite difference)."""
    a, b = leaves(old), leaves(new)
    worst, where, failing = 0.0, "", 0
    for key in sorted(set(a) | set(b)):
        d = difference(a[key], b[key]) if key in a and key in b else math.inf
        failing += d > tolerance
        if d > worst:
            worst, where = d, key
    return {"max_abs_difference": worst, "where": where, "failing": failing,
            "leaves": len(set(a) | set(b)), "tolerance": tolerance, "pass": failing == 0}


def through_first_drop(records):
    """The number of AQS records up to and with the first stress drop (all if none)."""
    stress = np.array([r["shear_stress"] for r in records])
    steps = np.diff(stress)
    if len(steps) == 0:
        return len(records)
    loading = np.sign(np.median(steps)) or 1.0
    typical = float(np.median(np.abs(steps)))
    drops = np.flatnonzero(-loading * steps > DROP_FRACTION * typical)
    return int(drops[0]) + 2 if len(drops) else len(records)


def curve(records, end):
    """The stress-strain curve of AQS records, up to record ``end``."""
    return [{"strain": r["strain"], "shear_stress": r["shear_stress"]} for r in records[:end]]


def same_answers(old, new):
    """The checks of ``--same-answers``: ``{name: comparison}`` (see compare_values).

    Each AQS curve is checked through its first stress drop (what must agree)
    and, for information, over all its steps (``"counts": False``: after a
    drop two correct codes may land in different minima)."""
    checks = {}
    for name, label in (("fire", "FIRE"), ("newton", "Newton")):
        a, b = old["aqs"][name], new["aqs"][name]
        end = through_first_drop(a)
        drop = "no stress drop" if end == len(a) else f"the first drop at step {end - 1}"
        for upto, what, counts in ((end, f"steps 0-{end - 1}, through {drop}", True),
                                   (len(a), f"all {len(a)} records, steps 0-{len(a) - 1} "
                                    "(information)", False)):
            result = compare_values(curve(a, upto), curve(b, upto), AQS_TOLERANCE)
            if len(a) != len(b):            # a run cut short fails, even before the drop
                result.update({"pass": False, "failing": result["failing"] + 1})
            result["counts"] = counts
            checks[f"AQS with {label}: strain and shear stress, {what}"] = result
    checks[f"elastic_constants: {len(old['elastic'])} fields and properties"] = \
        compare_values(old["elastic"], new["elastic"], ELASTIC_TOLERANCE)
    checks[f"sweep records ({len(old['sweep'])} and {len(new['sweep'])}), time fields "
           "removed"] = compare_values(old["sweep"], new["sweep"], 0.0)
    return checks


def answers_table(checks):
    lines = ["| check | max abs difference (where) | leaves differing | tolerance | result |",
             "|---|---|---|---|---|"]
    for name, c in checks.items():
        tolerance = "identical" if c["tolerance"] == 0 else f"{c['tolerance']:g}"
        where = f" ({c['where']})" if c["where"] else ""
        verdict = "pass" if c["pass"] else "FAIL" if c.get("counts", True) else "differs"
        lines.append(f"| {name} | {c['max_abs_difference']:.3g}{where} | {c['failing']} of "
                     f"{c['leaves']} | {tolerance} | {verdict} |")
    return lines


def run_same_answers(trees, args, scratch):
    """Each tree's figures (one worker each), compared; the checks and the errors."""
    results, errors = {}, []
    for label, tree in trees.items():
        log(f"answers of {label} ...")
        try:
            results[label] = run_worker(tree, "answers", args, scratch)
        except (WorkerError, subprocess.TimeoutExpired) as exc:
            errors.append(f"answers, {label}: {exc}")
    if errors:
        return None, errors
    checks = same_answers(results["old"], results["new"])
    errors += [f"not the same answers: {name}" for name, c in checks.items()
               if not c["pass"] and c.get("counts", True)]
    return {"checks": checks, "api": {label: r.pop("api") for label, r in results.items()},
            "answers": results}, errors


def write_json(path, info, table, errors):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"info": info, "results": table, "errors": errors}, indent=1) + "\n")


def parse_args(argv=None):
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(prog="python -m benchmarks.compare",
                                description=__doc__.splitlines()[0])
    p.add_argument("--old", type=Path, required=True, help="the tree before the change")
    p.add_argument("--new", type=Path, required=True, help="the tree after the change")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="fewer calls; shear.py to strain 0.05")
    p.add_argument("--same-answers", action="store_true",
                   help="time nothing: check that both trees compute the same figures")
    p.add_argument("--json", type=Path, default=None,
                   help="default: benchmarks/results/compare.json (compare_answers.json)")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error("--rounds must be at least 1")
    for tree in (args.old, args.new):
        if not (tree / "ase_granular" / "__init__.py").is_file():
            p.error(f"{tree} has no ase_granular package")
    if args.json is None:
        args.json = here / "results" / ("compare_answers.json" if args.same_answers
                                        else "compare.json")
    return args


def main(argv=None):
    args = parse_args(argv)
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    info = machine_info(args, trees)
    with tempfile.TemporaryDirectory(prefix="compare-") as scratch:
        try:
            warm_up(trees, args, scratch)
        except WorkerError as exc:
            log(f"ERROR while warming up, nothing run: {exc}")
            return 2
        if args.same_answers:
            results, errors = run_same_answers(trees, args, scratch)
        else:
            values, errors = run_rounds(trees, args, scratch)
            results = {stat: summarise(values[stat]) for stat in STATS}
    info["load_average_end"] = os.getloadavg()
    for label, tree in trees.items():
        if source_hash(tree) != info["trees"][label]["source_hash"]:
            errors.append(f"the {label} tree's sources changed during the run")
    write_json(args.json, info, results, errors)
    if args.same_answers:
        lines = header(info)
        if results is not None:
            lines += ["", f"Newton and Sweep from: old {results['api']['old']}, new "
                      f"{results['api']['new']}", ""] + answers_table(results["checks"])
        print("\n".join(lines))
    else:
        print(markdown(info, results))
    for e in errors:
        log(f"ERROR: {e}")
    log(f"wrote {args.json}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())

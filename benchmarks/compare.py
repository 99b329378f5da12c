"""Before/after speed of two ase-granular source trees, interleaved, in one sitting.

    python benchmarks/compare.py --old /tmp/old --new /work/main --rounds 5 [--quick]

Prints two markdown tables (case | old | new | new/old; see the statistics
below) with the machine, the date, the exact command and the git commit of
each tree, ready to paste into the docs, and writes the same results to ``benchmarks/results/compare.json``
(``--json`` to change; ``benchmarks/results/`` is git-ignored).

Cases (public API only, the same in both trees):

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

Systems: ``random_packing(n, 0.9, tilt=0.1, seed=1)`` relaxed with FIRE
(N = 1024 to fmax 1e-6, N = 16384 to fmax 1e-3).  They are relaxed once per
sitting by the *old* tree and saved (positions, cell, radii), so both trees
time exactly the same configurations, whatever the new tree's FIRE does.

Method: every measurement runs in a fresh subprocess with ``PYTHONPATH=<tree>``
(this file invoked as ``--worker <case>``, JSON on stdout); the worker checks
that ``ase_granular`` was imported from ``<tree>`` and fails otherwise (the
warm-up worker prints ``ase_granular.__file__`` to stderr).  Each tree is
warmed once before timing (numba compiles into the tree's ``__pycache__``,
and ``shear.py`` runs once untimed); each worker also makes untimed warm-up
calls before its timed ones.  Rounds interleave the trees: for every round
and every case the old and the new worker run back to back, and which goes
first alternates from round to round.  Only one benchmark process runs at a
time.  Within a round a worker times its calls in batches until it has at
least the number of calls given above and at least 2 s of timed calls
(1 s with ``--quick``; half that for 5b), so that its calls spread over a
few seconds.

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
import gc
import hashlib
import json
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

PHI, TILT, SEED = 0.9, 0.1, 1
SMALL_N, LARGE_N = 1024, 16384
RELAX_FMAX = {SMALL_N: 1e-6, LARGE_N: 1e-3}
MOVE = 1e-4                 # size of the untimed moves, in mean diameters
FIRE_STEPS = 300
TIMED_SECONDS, QUICK_SECONDS = 2.0, 1.0   # least timed time per figure and round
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
]
# cases in the order each round runs them; "shear" runs in the parent
CASES = ["forces", "fire", "hessian", "shear", "rebuild"]
# a round's figure: the median over all its calls, or its least batch median
STATS = {"median": "", "best": "_best"}
STAT_TITLES = {
    "median": "Per round: the median over all of the round's calls.",
    "best": "Per round: the least median of a batch of calls (~100 calls of case 1, one FIRE "
            "run of 300 steps, 2 Hessians, 1 build, 10 cached calls; case 4 as above), "
            "less sensitive to other load on the machine.",
}


# ====================================================================== worker
# Everything below up to the parent section runs inside a subprocess whose
# PYTHONPATH is one tree; ase_granular is only imported here.

def import_checked(tree, announce=False):
    """Import ase_granular, fail unless it comes from ``tree``; return its file."""
    import ase_granular
    module = Path(ase_granular.__file__).resolve()
    if not module.is_relative_to(Path(tree).resolve()):
        sys.exit(f"ase_granular imported from {module}, not from the tree {tree}")
    if announce:
        print(f"[{tree}] ase_granular.__file__ = {ase_granular.__file__}", file=sys.stderr)
    return str(module)


def fire_parameters_function():
    """``fire_parameters``: in ``optimize`` after the redesign, ``jamming`` before it."""
    try:
        from ase_granular.optimize import fire_parameters
    except ImportError:
        from ase_granular.jamming import fire_parameters
    return fire_parameters


def relaxed_packing(n, fmax):
    """``random_packing(n, 0.9, tilt=0.1, seed=1)`` relaxed by FIRE to ``fmax``."""
    from ase_granular import GranularCalculator, random_packing
    from ase_granular.optimize import FIRE
    atoms = random_packing(n, PHI, tilt=TILT, seed=SEED)
    atoms.calc = GranularCalculator()
    FIRE(atoms, logfile=None, **fire_parameters_function()(atoms)).run(fmax=fmax, steps=1_000_000)
    return atoms


def load_packing(data, n):
    """The saved relaxed packing of ``n`` discs, with a fresh GranularCalculator."""
    from ase_granular import GranularCalculator, random_packing
    saved = np.load(Path(data) / f"relaxed_{n}.npz")
    atoms = random_packing(n, PHI, tilt=TILT, seed=SEED)
    atoms.set_cell(saved["cell"])
    atoms.set_positions(saved["positions"])
    atoms.arrays["radius"] = saved["radius"].copy()
    atoms.calc = GranularCalculator()
    return atoms


def nearby_positions(atoms, count=8):
    """``count`` position sets within ~``MOVE`` mean diameters of ``atoms``' positions."""
    scale = MOVE * 2.0 * float(atoms.arrays["radius"].mean())
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(count):
        p = atoms.get_positions()
        p[:, :2] += rng.normal(scale=scale, size=(len(p), 2))
        frames.append(p)
    return frames


def timed_batches(run, batch, min_calls, min_seconds, prepare=None):
    """Time calls of ``run()`` in batches of ``batch``; return one array of seconds per batch.

    Batches go on until there are at least ``min_calls`` calls and
    ``min_seconds`` of timed calls, so that a round's calls spread over a
    couple of seconds.  ``prepare(i)`` runs untimed before call ``i``.
    """
    batches, calls, total = [], 0, 0.0
    gc.collect()
    while calls < min_calls or total < min_seconds:
        out = np.empty(batch)
        for j in range(batch):
            if prepare is not None:
                prepare(calls + j)
            t0 = time.perf_counter()
            result = run()
            out[j] = time.perf_counter() - t0
            del result          # freeing a large result stays outside the clock
        batches.append(out)
        calls += batch
        total += float(out.sum())
    return batches


def figures(key, batches, scale):
    """``key``: median over all calls; ``key_best``: the least batch median (scaled)."""
    calls = np.concatenate(batches)
    return {key: scale * float(np.median(calls)),
            f"{key}_best": scale * float(min(np.median(b) for b in batches)),
            f"{key}_calls": int(len(calls))}


def timed_seconds(args):
    return QUICK_SECONDS if args.quick else TIMED_SECONDS


def worker_prepare(args):
    """Relax the two systems once and save them for every worker of both trees."""
    for n, fmax in RELAX_FMAX.items():
        t0 = time.perf_counter()
        atoms = relaxed_packing(n, fmax)
        np.savez(Path(args.data) / f"relaxed_{n}.npz", positions=atoms.get_positions(),
                 cell=atoms.cell.array, radius=atoms.arrays["radius"])
        print(f"relaxed N={n}: max |F| = {np.abs(atoms.get_forces()).max():.2g} "
              f"in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return {}


def worker_warm(args):
    """Compile (or load from numba's cache) everything the cases use, on a small system."""
    from ase_granular import GranularCalculator
    atoms = relaxed_packing(64, 1e-6)
    atoms.get_forces()
    atoms.get_stress()
    atoms.calc.get_hessian(atoms)
    atoms.calc = GranularCalculator()
    atoms.get_forces()
    return {}


def worker_forces(args):
    """Case 1: get_forces + get_stress with a cached list, us per call."""
    atoms = load_packing(args.data, SMALL_N)
    frames = nearby_positions(atoms)

    def move(i):
        atoms.set_positions(frames[i % len(frames)])

    def call():
        atoms.get_forces()
        atoms.get_stress()

    timed_batches(call, 50, 50, 0.0, move)
    batches = timed_batches(call, 100, 500 if args.quick else 2000, timed_seconds(args), move)
    return figures("forces_stress_us", batches, 1e6)


def worker_fire(args):
    """Case 2: FIRE steps from a relaxed packing, us per step (a batch: one run)."""
    from ase_granular.optimize import FIRE
    atoms = load_packing(args.data, SMALL_N)
    start = atoms.get_positions()
    params = fire_parameters_function()(atoms)
    current, steps = [], set()

    def fresh_fire(i):
        if current:
            steps.add(current.pop().nsteps)
        atoms.set_positions(start)
        atoms.get_forces()      # the list is up to date before the clock starts
        current.append(FIRE(atoms, logfile=None, **params))

    def run():
        current[-1].run(fmax=1e-14, steps=FIRE_STEPS)

    timed_batches(run, 1, 2, 0.0, fresh_fire)
    batches = timed_batches(run, 1, 3 if args.quick else 10, timed_seconds(args), fresh_fire)
    steps.add(current.pop().nsteps)
    if steps != {FIRE_STEPS}:
        sys.exit(f"FIRE runs took {sorted(steps)} steps, not {FIRE_STEPS} (converged?)")
    return figures("fire_step_us", batches, 1e6 / FIRE_STEPS)


def worker_hessian(args):
    """Case 3: the Hessian at N = 16384, ms per call."""
    atoms = load_packing(args.data, LARGE_N)
    atoms.get_forces()

    def call():
        return atoms.calc.get_hessian(atoms)

    timed_batches(call, 2, 2, 0.0)
    batches = timed_batches(call, 2, 5 if args.quick else 20, timed_seconds(args))
    return figures("hessian_ms", batches, 1e3)


def worker_rebuild(args):
    """Case 5: fresh calculator + get_forces vs cached get_forces, N = 16384, ms."""
    from ase_granular import GranularCalculator
    atoms = load_packing(args.data, LARGE_N)
    frames = nearby_positions(atoms, count=4)

    def fresh(i):
        atoms.set_positions(frames[i % len(frames)])
        atoms.calc = GranularCalculator()

    def move(i):
        atoms.set_positions(frames[i % len(frames)])

    timed_batches(atoms.get_forces, 1, 1, 0.0, fresh)
    out = figures("fresh_forces_ms", timed_batches(
        atoms.get_forces, 1, 3 if args.quick else 10, timed_seconds(args), fresh), 1e3)
    timed_batches(atoms.get_forces, 3, 3, 0.0, move)
    out.update(figures("cached_forces_ms", timed_batches(
        atoms.get_forces, 10, 10 if args.quick else 30, timed_seconds(args) / 2, move), 1e3))
    for suffix in ("", "_best"):
        out[f"rebuild_ms{suffix}"] = out[f"fresh_forces_ms{suffix}"] - \
            out[f"cached_forces_ms{suffix}"]
    return out


WORKERS = {"prepare": worker_prepare, "warm": worker_warm, "forces": worker_forces,
           "fire": worker_fire, "hessian": worker_hessian, "rebuild": worker_rebuild}


def worker_main(args):
    module = import_checked(args.tree, announce=args.worker == "warm")
    result = WORKERS[args.worker](args)
    result["module"] = module
    print(json.dumps(result))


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
    """Run this file as ``--worker case`` under ``tree``; return its JSON result."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", case,
           "--tree", str(tree), "--data", str(scratch)] + (["--quick"] if args.quick else [])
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


def git_commit(tree):
    """Short commit of ``tree``, marked when tracked files have uncommitted changes."""
    def git(*a):
        return subprocess.run(["git", "-C", str(tree), *a], capture_output=True,
                              text=True).stdout.strip()
    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    if git("status", "--porcelain", "--untracked-files=no"):
        commit += " + uncommitted changes"
    return commit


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
        "command": "python " + shlex.join(sys.argv),
        "date": datetime.now().astimezone().isoformat(timespec="seconds"),
        "host": platform.node(), "nproc": len(os.sched_getaffinity(0)),   # uname -n, nproc
        "python": platform.python_version(), "numpy": np.__version__,
        "numba": numba.__version__, "ase": ase.__version__,
        "rounds": args.rounds, "quick": args.quick,
        "trees": {label: {"path": str(tree), "commit": git_commit(tree),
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
        f"- {info['rounds']} interleaved rounds{' (--quick)' if info['quick'] else ''}; "
        "each cell: median [min, max] over rounds; new/old: the per-round ratios",
    ]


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


def write_json(path, info, table, errors):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"info": info, "results": table, "errors": errors}, indent=1) + "\n")


def parse_args(argv=None):
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", type=Path, help="the tree before the change")
    p.add_argument("--new", type=Path, help="the tree after the change")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="fewer calls; shear.py to strain 0.05")
    p.add_argument("--json", type=Path, default=here / "results" / "compare.json")
    p.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    p.add_argument("--tree", help=argparse.SUPPRESS)
    p.add_argument("--data", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker is None:
        if args.old is None or args.new is None:
            p.error("--old and --new are required")
        if args.rounds < 1:
            p.error("--rounds must be at least 1")
        for tree in (args.old, args.new):
            if not (tree / "ase_granular" / "__init__.py").is_file():
                p.error(f"{tree} has no ase_granular package")
    return args


def main(argv=None):
    args = parse_args(argv)
    if args.worker:
        return worker_main(args)
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    info = machine_info(args, trees)
    with tempfile.TemporaryDirectory(prefix="compare-") as scratch:
        try:
            warm_up(trees, args, scratch)
        except WorkerError as exc:
            log(f"ERROR while warming up, nothing timed: {exc}")
            return 2
        values, errors = run_rounds(trees, args, scratch)
    for label, tree in trees.items():
        if source_hash(tree) != info["trees"][label]["source_hash"]:
            errors.append(f"the {label} tree's sources changed during the run")
    tables = {stat: summarise(values[stat]) for stat in STATS}
    write_json(args.json, info, tables, errors)
    print(markdown(info, tables))
    for e in errors:
        log(f"ERROR: {e}")
    log(f"wrote {args.json}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())

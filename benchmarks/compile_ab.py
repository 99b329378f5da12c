"""The cold compile of a first ``get_forces()`` then ``get_stress()``: this tree against another.

    git worktree add <before> 66d4f56        # the tree to compare with (any commit)
    python -m benchmarks compile_ab --before <before>          # 2 rounds
    python -m benchmarks compile_ab --before <before> --rounds 3
    python -m benchmarks compile_ab                            # this tree only
    python -m benchmarks compile_ab --smoke    # this tree, one run on the existing cache

Each run is a fresh interpreter with ``PYTHONPATH`` set to the tree (so that
its ``ase_granular`` is imported) and a fresh, empty ``NUMBA_CACHE_DIR``:
import the package, build ``random_packing(64, 0.9, tilt=0.1, seed=1)`` with
``GranularCalculator()``, then time ``get_forces()`` and ``get_stress()``
(the first use: numba compiles what they need).  The probe is a few lines
given on the command line (:data:`PROBE`), so it runs the same on any
commit whose package has these names.  The trees alternate within a round
and the order alternates from round to round, so that the shared machine's
load falls on both alike.  Printed per tree: the import time and the first
``get_forces()`` + ``get_stress()`` of every run, and their range.
(``suite --only compile`` is the per-entry-point table of one tree.)
``--smoke`` runs this tree once on the existing cache (the code path, not a
cold compile).  Nothing asserts on a time.
"""
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from .study import ROOT, Study, changed_files, commit_text, git_commit

PROBE = """
import json, time
t0 = time.perf_counter()
import ase_granular
from ase_granular import GranularCalculator, random_packing
t1 = time.perf_counter()
atoms = random_packing(64, 0.9, tilt=0.1, seed=1)
atoms.calc = GranularCalculator()
t2 = time.perf_counter()
atoms.get_forces()
t3 = time.perf_counter()
atoms.get_stress()
t4 = time.perf_counter()
print(json.dumps({"package": ase_granular.__file__, "import_s": t1 - t0,
                  "forces_s": t3 - t2, "stress_s": t4 - t3, "first_fs_s": t4 - t2}))
"""


def probe(tree, cache=None):
    """One fresh process on ``tree``: its JSON (``cache``: a NUMBA_CACHE_DIR, else as is)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                          text=True, check=True, cwd=tempfile.gettempdir())
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(out["package"]).resolve().is_relative_to(Path(tree).resolve()):
        raise RuntimeError(f"the probe of {tree} imported {out['package']} instead")
    return out


def cold(tree):
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        return probe(tree, cache)


class CompileAB(Study):
    """The runs of the module docstring."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--before", type=Path, default=None,
                            help="another checkout to compare with (git worktree add ...)")
        parser.add_argument("--rounds", type=int, default=2)

    @classmethod
    def smoke(cls, options):
        """This tree, one run, on the existing cache."""
        options.before, options.rounds = None, 1

    def run(self):
        o = self.options
        trees = {"this tree": ROOT}
        if o.before is not None:
            trees["before"] = o.before.resolve()
        runs = {name: [] for name in trees}
        for r in range(o.rounds):
            for name in (list(trees) if r % 2 == 0 else list(trees)[::-1]):
                runs[name].append(probe(trees[name]) if o.smoke else cold(trees[name]))
                self.log(f"round {r + 1}: {name} {runs[name][-1]['first_fs_s']:.2f} s")
        return {"trees": {name: {"path": str(tree), "commit": commit_text(git_commit(tree), changed_files(tree))}
                          for name, tree in trees.items()},
                "rounds": o.rounds, "cold": not o.smoke, "runs": runs}

    def report(self, results):
        cache = "a fresh NUMBA_CACHE_DIR each run" if results["cold"] else "the existing cache"
        lines = [f"first get_forces() + get_stress(), 64 discs, {cache}; "
                 f"{results['rounds']} rounds", "",
                 "| tree | commit | runs | import s | get_forces() s | get_stress() s | "
                 "first F+S s, each run | median (range) |",
                 "|---|---|---:|---|---|---|---|---|"]
        for name, rows in results["runs"].items():
            fs = [x["first_fs_s"] for x in rows]

            def span(key):
                v = [x[key] for x in rows]
                return f"{min(v):.2f}-{max(v):.2f}"
            lines.append(f"| {name} | {results['trees'][name]['commit']} | {len(rows)} | "
                         f"{span('import_s')} | {span('forces_s')} | {span('stress_s')} | "
                         f"{', '.join(f'{x:.2f}' for x in fs)} | {statistics.median(fs):.2f} "
                         f"({min(fs):.2f}-{max(fs):.2f}) |")
        return "\n".join(lines)


STUDY = CompileAB

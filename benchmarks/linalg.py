"""The linear algebra of Newton's step: the package's factorisation and CG against others.

    python -m benchmarks linalg                           # N = 1024, 4096, 16384, 65536
    python -m benchmarks linalg --smoke                   # N = 256, one repeat, seconds
    python -m benchmarks linalg --sizes 1024,4096 --repeats 5
    python -m benchmarks linalg --only "factorise,CHOLMOD s"   # some cases only
    python -m benchmarks linalg --report benchmarks/results/linalg.json   # re-print

The study behind ``docs/linalg.md`` (whose tables were measured at the
commits their stamps name, with the solvers of those commits, some of them
copied into this script then; they are not this script's rows).

For each N a mechanically stable packing (``random_packing(N, 0.87, seed=N)``,
``GranularCalculator()``, the package FIRE to ``fmax = 1e-10``; cached as
``.npz`` in ``--cache``, default ``benchmarks/results/linalg-cache``) gives
the backbone Newton matrix ``A0`` as ``Newton`` assembles it, through the
package's public rooms: ``calc.get_hessian``, the rattlers of
``ase_granular.backbone.rattlers`` and ``backbone.backbone_system`` (the
rattlers decoupled, the best-connected disc pinned, in place); and ``b0``, the affine shear forces ``Xi``
(``elasticity.affine_part``, column ``2 eta_xy``; zero on the rattlers): the
right-hand side of the AQS linear-response predictor.  The next AQS step's
``A1, b1`` are the same at the next minimum: ``cell.apply_shear(atoms, 1e-4,
cell)`` then FIRE to ``1e-10`` again (cached too), with A0's pin.  The
affine state itself is only reported (its pattern change and negative
pivots): if its matrix is indefinite (a plastic event ahead) the step is
taken the other way, ``-1e-4``, so that ``A1`` is that of an elastic step,
the common case.  So the ``A1`` cases (refactorisation in a kept ordering,
stale factors and hierarchies, warm starts) are those of the predictor solve
at step k + 1 with what step k left, with the same pin.  Every case solves
to ``||b - A x|| <= 1e-10 ||b||`` (direct solvers: one solve, plus
iterative-refinement steps if needed, counted) and reports its setup and
solve time (median of the repeats, min..max), its iterations, the factor or
hierarchy size and the peak RSS above the process's resident set before the
case (``/proc/self/clear_refs``).  All the cases of one N run interleaved,
repeat after repeat, so that the shared machine's load falls on all alike.
BLAS runs single-threaded (the harness pins it): the machine has two shared
cores.

Cases
-----
- ``factorise``: :func:`ase_granular.linalg.factorise` (its ``method``
  chosen by size, and each method forced: ``ldl``, the compiled up-looking
  ``L D L^T``; ``superlu``, SuperLU's supernodal one read as ``L D L^T``),
  solved by the package's :func:`ase_granular.linalg.cg` preconditioned by
  the factor (one iteration on a current factor), as Newton solves.
- ``factorise in A0's order (A1)``: ``factorise(A1, order=factor0.q)``, as
  Newton refactorises in a kept order.
- ``stale factor -> cg (A1)``: ``A0``'s default factor preconditioning
  ``linalg.cg`` on ``A1`` (from zero, as a Newton direction; and warm: the
  correction from ``A0``'s solution, ``cg`` on the residual).
- ``superlu MMD`` / ``superlu COLAMD``: ``scipy.sparse.linalg.splu`` with that
  ordering and its default (partial) pivoting; ``lu.solve``.
- ``cholmod``: scikit-sparse, ``simplicial`` / ``supernodal`` with AMD or METIS
  (skipped, with the reason, if ``sksparse`` does not import); ``refactor``:
  ``A0``'s symbolic analysis reused for ``A1`` (numeric factorisation only).
- ``ILU-PCG``: ``spilu`` (scipy's defaults; and the ``basic`` drop rule with a
  symmetric ordering and diagonal pivots at two drop tolerances) as the
  preconditioner of ``scipy.sparse.linalg.cg``, at most 500 iterations.
- ``AMG-PCG``: pyamg smoothed aggregation on the 2x2 block (BSR) matrix,
  near-null space the two translations, symmetric, with the default and the
  energy-minimising prolongation smoother, one V-cycle preconditioning
  ``cg``; ``stale AMG``: ``A0``'s hierarchy on ``A1``, from zero and warm from
  ``A0``'s solution (the AQS use).  Skipped with a message without pyamg
  (``python -m pip install pyamg``; not a dependency of the package).
- ``Jacobi-PCG``: ``cg`` with the inverse diagonal, at most 20000 iterations.

Nothing asserts on a time.
"""
import gc
import json
import os
import platform
import statistics
import warnings
from pathlib import Path

import scipy

from .linalg_cases import (BASE, CHOLMOD, MAX_N, ONLY, PHI, PYAMG, RTOL, SIZES, STRAIN,
                           System, cases, cholmod, fixed_malloc_thresholds, next_step, packing,
                           pyamg, reset_peak)
from .study import RESULTS, Study


# ------------------------------------------------------------------ driver
def measure(system, repeats, log):
    """Every case ``repeats`` times, interleaved; returns name -> summary."""
    skipped = {name: reason for name, (limit, reason) in MAX_N.items() if system.n > limit}
    runs = {name: [] for name, _, _ in cases()}
    peaks = {name: [] for name, _, _ in cases()}
    for repeat in range(repeats):
        for name, _, run in cases():
            if name in skipped:
                continue
            if system.n >= 4096:           # ~0.1 s a call: only where memory matters
                gc.collect()
            BASE[0] = reset_peak()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out = run(system)
            peaks[name].append(out["peak_rss_mb"])
            runs[name].append(out)
            log(f"  N={system.n} repeat {repeat + 1}/{repeats} {name}: "
                f"{out['setup_s'] + out['solve_s']:.4g} s, {out['iterations']} it, "
                f"res {out['residual']:.1e}")
    summary = {}
    for name, family, _ in cases():
        if name in skipped:
            summary[name] = {"family": family, "skipped": f"skipped above N = "
                             f"{MAX_N[name][0]}: {skipped[name]}"}
            continue
        rs = runs[name]
        entry = {"family": family}
        for key in ("setup_s", "solve_s"):
            values = [r[key] for r in rs]
            entry[key] = {"median": statistics.median(values), "min": min(values),
                          "max": max(values), "values": values}
        totals = [r["setup_s"] + r["solve_s"] for r in rs]
        entry["total_s"] = {"median": statistics.median(totals), "min": min(totals),
                            "max": max(totals), "values": totals}
        last = rs[-1]
        for key in ("iterations", "residual", "nnz", "factor_mb", "converged", "note"):
            entry[key] = last[key]
        known = [p for p in peaks[name] if p is not None]
        entry["peak_rss_mb"] = max(known) if known else None
        summary[name] = entry
    return summary


def fmt_time(t):
    m, lo, hi = t["median"], t["min"], t["max"]
    if m == 0.0 and hi == 0.0:
        return "-"
    if len(t["values"]) == 1:
        return f"{m:.3g}"
    return f"{m:.3g} ({lo:.3g}..{hi:.3g})"


def table(system_summary, results):
    s = system_summary
    lines = [f"**N = {s['N']}**: {s['rows']} rows, nnz(A) = {s['nnz_A']}, "
             f"{s['rattlers']} rattlers, z = {s['contacts_per_backbone_disc']:.2f}, "
             f"p = {s['pressure']:.3g}, {s['negative_pivots']} negative pivots, "
             f"assembly {s['assembly_s'] * 1e3:.3g} ms. The strain step {s['strain']:g} changes "
             f"{s['affine_pattern_changes']} entries of the pattern (affine; "
             f"{s['affine_negative_pivots']} negative pivots there), "
             f"{s['pattern_changes']} once relaxed (A1)",
             "",
             "| solver | setup s | solve s | total s | it. | nnz | factor MB | peak RSS MB "
             "| residual | note |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for name, r in results.items():
        if "skipped" in r:
            lines.append(f"| {name} | | | | | | | | | {r['skipped']} |")
            continue
        nnz = "" if r["nnz"] is None else f"{r['nnz'] / 1e6:.3g}M"
        mb = "" if r["factor_mb"] is None else f"{r['factor_mb']:.3g}"
        peak = "" if r["peak_rss_mb"] is None else f"{r['peak_rss_mb']:.3g}"
        mark = "" if r["converged"] else " **x**"
        lines.append(f"| {name} | {fmt_time(r['setup_s'])} | {fmt_time(r['solve_s'])} | "
                     f"{fmt_time(r['total_s'])} | {r['iterations']} | {nnz} | {mb} | {peak} | "
                     f"{r['residual']:.1e}{mark} | {r['note']} |")
    return "\n".join(lines)


SUMMARY_ROWS = ("linalg.factorise", "factorise in A0's order (A1)",
                "linalg.factorise method=ldl", "linalg.factorise method=superlu",
                "stale factor -> cg (A1)", "stale factor -> cg warm (A1)",
                "CHOLMOD simplicial AMD", "CHOLMOD supernodal METIS", "CHOLMOD refactor (A1)",
                "ILU-PCG basic 1e-3", "AMG-PCG SA energy", "stale AMG -> PCG warm (A1)",
                "Jacobi-PCG")
MEMORY_ROWS = ("linalg.factorise method=ldl", "linalg.factorise method=superlu",
               "SuperLU COLAMD", "CHOLMOD supernodal METIS")


def summary_table(everything):
    sizes = [entry["system"]["N"] for entry in everything]
    lines = ["| total s (median) | " + " | ".join(f"N = {n}" for n in sizes) + " |",
             "|---|" + "---:|" * len(sizes)]
    for name in SUMMARY_ROWS:
        cells = []
        for entry in everything:
            r = entry["results"].get(name)
            if r is None or "skipped" in r:
                cells.append("")
                continue
            cell = f"{r['total_s']['median']:.3g}"
            if r["iterations"] and r["family"] != "direct":
                cell += f" ({r['iterations']} it)"
            if not r["converged"]:
                cell += " x"
            cells.append(cell)
        if any(cells):
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for name in MEMORY_ROWS:
        cells = []
        for entry in everything:
            r = entry["results"].get(name)
            if r is None or "skipped" in r:
                cells.append("")
                continue
            peak = r["peak_rss_mb"]
            cells.append(f"{r['factor_mb']:.3g} / {peak:.3g}" if peak is not None
                         else f"{r['factor_mb']:.3g}")
        if any(cells):
            lines.append(f"| {name}: factor MB / peak RSS MB | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def versions():
    return {"scipy": scipy.__version__, "pyamg": getattr(pyamg, "__version__", None),
            "scikit-sparse": _sksparse_version(), "cpu": _cpu(),
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}


def _cpu():
    try:
        with open("/proc/cpuinfo") as handle:
            return next(line.split(":", 1)[1].strip() for line in handle
                        if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor()


def _sksparse_version():
    if cholmod is None:
        return None
    try:
        from importlib.metadata import version
        return version("scikit-sparse")
    except Exception:        # noqa: BLE001 - a version string is only a label here
        return "?"


class Linalg(Study):
    """The cases of the module docstring at each N, interleaved, repeat after repeat."""

    @classmethod
    def arguments(cls, parser):
        parser.add_argument("--sizes", default=",".join(map(str, SIZES)),
                            help="comma-separated N (default 1024,4096,16384,65536)")
        parser.add_argument("--repeats", type=int, default=3)
        parser.add_argument("--cache", type=Path, default=RESULTS / "linalg-cache",
                            help="packings cached here ('' : none)")
        parser.add_argument("--quiet", action="store_true",
                            help="no per-case progress on stderr")
        parser.add_argument("--report", type=Path,
                            help="re-print the tables of a results file and exit")
        parser.add_argument("--only", default="",
                            help="comma list of substrings of case names: run just those")

    @classmethod
    def smoke(cls, options):
        """N = 256, one repeat, no warm-up pass (a check that it runs)."""
        options.sizes, options.repeats = "256", 1

    def setup(self):
        o = self.options
        self.save = o.report is None
        if o.report is not None:
            return
        fixed_malloc_thresholds()
        ONLY[:] = [word for word in o.only.split(",") if word]
        for message in (PYAMG, CHOLMOD):
            if message:
                self.log(message)
        if not o.smoke:                 # compile and import everything before any timing
            warm, _ = packing(64, None, seed=1)
            affine, relaxed, _, strain = next_step(warm, None, seed=1)
            measure(System(warm, affine, relaxed, strain), 1, lambda message: None)

    def run(self):
        o = self.options
        if o.report is not None:
            saved = json.loads(o.report.read_text())
            return saved.get("results", saved)
        cache = o.cache if str(o.cache) else None
        log = (lambda message: None) if o.quiet else self.log
        everything = []
        for n in [int(s) for s in o.sizes.split(",") if s]:
            atoms, built = packing(n, cache)
            if built:
                log(f"N={n}: packing relaxed in {built:.1f} s")
            affine, relaxed, relaxed_s, strain = next_step(atoms, cache)
            if relaxed_s:
                log(f"N={n}: strain step {strain:g} relaxed in {relaxed_s:.1f} s")
            system = System(atoms, affine, relaxed, strain)
            results = measure(system, o.repeats, log)
            everything.append({"system": system.summary(), "packing_s": built,
                               "results": results})
            del system
            gc.collect()
        return {"versions": versions(), "repeats": o.repeats, "rtol": RTOL, "strain": STRAIN,
                "phi": PHI, "sizes": everything}

    def report(self, results):
        v = results["versions"]
        lines = [f"{v['cpu']}; scipy {v['scipy']}, pyamg {v['pyamg']}, scikit-sparse "
                 f"{v['scikit-sparse']}; BLAS threads {v['blas_threads']}; median of "
                 f"{results['repeats']} (min..max)", "", summary_table(results["sizes"])]
        for entry in results["sizes"]:
            lines += ["", table(entry["system"], entry["results"])]
        return "\n".join(lines)


STUDY = Linalg

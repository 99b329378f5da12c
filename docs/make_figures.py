"""Regenerate every picture and measured table of the README and docs/ from the current code.

    python docs/make_figures.py             # full: every figure and table, one process at a time
    python docs/make_figures.py --quick     # CI smoke, ~40 s: tiny sizes, into out/make_figures/quick
    python docs/make_figures.py --only shear phi_j
    python docs/make_figures.py --list      # what makes each picture and table, and how

Each job runs an example script exactly as a user would (``python
examples/<name>.py <arguments>``, in a subprocess, one after the other), then
copies its pictures with a stamp (a small line under the picture: the commit,
the command) and writes its tables, each with a stamp line (commit, machine,
wall time, command).

- The full mode writes the pictures into ``docs/`` and replaces the marked
  blocks of ``docs/workflows.md`` (between ``<!-- make_figures.py NAME: from
  here -->`` and ``<!-- make_figures.py NAME: to here -->``) with the new
  tables.  A job that fails leaves its pictures and blocks as they were.
- ``--quick`` runs the same code paths at tiny sizes, writes the pictures
  and a ``tables.md`` into ``out/make_figures/quick`` and never touches
  ``docs/``: its numbers mean nothing.
- The pictures of ``docs/performance.md`` (``time_vs_n.png``,
  ``time_vs_error.png``) and its tables come from the benchmarks
  (``python -m benchmarks suite``, several minutes, timings that need an idle
  machine): ``--benchmarks`` reruns them and stamps the two pictures; their
  tables are printed by the benchmark for ``docs/performance.md`` to be
  updated by hand (``--list`` names each table's command).

Each job also writes its rows of the conformance table (``docs/conformance.py``):
the full mode merges them by row into ``docs/conformance.json`` (the rows of
jobs not run stay as they were, with their own commits) and renders
``docs/conformance.md``; ``--quick`` renders the rows of its own run into
its work folder.

The commit of a stamp is ``git rev-parse --short HEAD`` at the start of the
run.  A stamp must name a commit that reproduces what it stamps, so the full
mode refuses to start (exit 2, naming the files) while tracked files of
``ase_granular/``, ``examples/``, ``benchmarks/`` or ``docs/make_figures.py``
differ from it: commit, then regenerate.  ``--quick`` runs all the same and
names in its stamps the files that differ from the commit.  Each picture carries its stamp
twice: in the strip under it and as the PNG text chunk ``Stamp`` (which the
tests read).  Work files and logs go to ``out/make_figures/<mode>/``.
"""
import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
import conformance  # noqa: E402  (docs/conformance.py: the rows of docs/conformance.md)

DOCS = ROOT / "docs"
WORKFLOWS = DOCS / "workflows.md"
BEGIN = "<!-- make_figures.py {name}: from here -->"
END = "<!-- make_figures.py {name}: to here -->"

#: the tables of docs/performance.md and the README's timing claims: made by the
#: benchmarks, not by this script (see --benchmarks and --list)
BENCHMARK_TABLES = [
    ("README 'Documentation': forces + stress of 1024 discs per call, FIRE step ratio",
     "python -m benchmarks suite --only percall,fire"),
    ("performance.md 'Per-call times' and time_vs_n.png", "python -m benchmarks suite"),
    ("performance.md 'The redesign, before and after'",
     "python -m benchmarks.compare --old <checkout> --new <checkout> --rounds 5"),
    ("performance.md 'Run-to-run variation and the FIRE ratio'",
     "python -m benchmarks suite --only percall,fire (several runs)"),
    ("performance.md 'Scaling to a million discs'", "python -m benchmarks suite --only percall"),
    ("performance.md 'Memory and compilation'",
     "python -m benchmarks suite --only memory / --only compile"),
    ("performance.md 'Speed versus error' and time_vs_error.png",
     "python -m benchmarks suite --only accuracy"),
    ("performance.md 'Skin study'", "python -m benchmarks suite --only skin"),
    ("performance.md 'Hessian and moduli'",
     "python -m benchmarks suite --only hessian (or python examples/vdos.py --timing 16384)"),
    ("performance.md 'Precision'", "python -m pytest tests/test_precision.py"),
    ("performance.md 'Newton on the exact Hessian'",
     "python -m benchmarks newton --repeats 7 --aqs-steps 50"),
]


# ------------------------------------------------------------------ stamps
MEASURED = ("ase_granular", "examples", "benchmarks", "docs/make_figures.py")


def commit_stamp():
    """``(stamp, changed)``: ``commit <short HEAD>``, and the measured files that differ from it."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    try:
        commit = git("rev-parse", "--short", "HEAD")
        changed = git("status", "--porcelain", "--untracked-files=no", "--", *MEASURED)
    except (OSError, subprocess.CalledProcessError):
        return "(not a git checkout)", []
    files = [line.split(maxsplit=1)[1] for line in changed.splitlines() if line.strip()]
    if not files:
        return f"commit {commit}", []
    shown = ", ".join(Path(f).name for f in files) if len(files) <= 8 else f"{len(files)} files"
    return f"commit {commit}, with changes to {shown} (not reproducible from it alone)", files


def machine():
    """The machine in a few words: cores and architecture."""
    return f"{os.cpu_count()}-core {platform.machine()}"


def load_average():
    """The 1-minute load average (NaN where the system has none)."""
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def stamp_png(source, target, text):
    """Copy the PNG ``source`` to ``target`` with ``text`` in a thin strip under it.

    The picture's pixels are copied unchanged (no resampling); the strip adds
    14 pixels at the bottom.
    """
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.image import imread

    image = imread(source)
    height, width = image.shape[:2]
    strip, dpi = 14, 100
    fig = Figure(figsize=(width / dpi, (height + strip) / dpi), dpi=dpi, facecolor="white")
    fig.figimage(image, xo=0, yo=strip, origin="upper")
    fig.text(1 - 4 / width, 3 / (height + strip), text, ha="right", va="bottom",
             fontsize=6.5, color="0.35")
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=dpi, metadata={"Stamp": text})


def stamp_line(context, seconds, commands):
    """The Stamp paragraph under a table (markdown blockquote)."""
    shown = " and ".join(f"`{c[0]}` ({c[1]:.0f} s)" if isinstance(c, tuple) else f"`{c}`"
                         for c in commands)
    low, high = min(context.loads), max(context.loads)
    load = f"{low:.1f}" if f"{low:.1f}" == f"{high:.1f}" else f"{low:.1f} to {high:.1f}"
    return (f"> **Stamp.**  {context.commit.capitalize()} · {context.machine}, load average "
            f"{load} (times grow with it) · {seconds:.0f} s · {shown} · regenerated by "
            "`python docs/make_figures.py`")


# ------------------------------------------------------------------ running examples
@dataclass
class Context:
    quick: bool
    work: Path
    commit: str
    machine: str
    failures: list = field(default_factory=list)
    loads: list = field(default_factory=list)    # load averages seen during the current job
    rows: list = field(default_factory=list)     # conformance rows of the jobs run


def conform(context, rows, commands):
    """Add the conformance ``rows`` of a job, stamped with the commit and its commands."""
    command = " and ".join(commands)
    context.rows += [dict(r, commit=context.commit, command=command) for r in rows]


def run(context, script, arguments, out, *, env=None, log_name=None, out_args=None):
    """Run ``python script *arguments --out out`` from the repository root; the wall time.

    ``script`` may be ``-m module ...``; ``out_args`` replaces ``--out out``
    for a command that names its output otherwise.

    Output goes to a log file in the work folder; a failure raises
    RuntimeError with the log's last lines.
    """
    if out.exists():
        shutil.rmtree(out)           # a sweep store would resume: start empty
    if out_args is not None:
        out.mkdir(parents=True)      # the command writes into it
    command = [sys.executable, *script.split(), *arguments,
               *(["--out", str(out)] if out_args is None else out_args)]
    log = context.work / f"{log_name or out.name}.log"
    context.loads.append(load_average())
    start = time.perf_counter()
    with open(log, "w") as f:
        print("$", " ".join(command), file=f, flush=True)
        done = subprocess.run(command, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                              env=dict(os.environ, ASE_GRANULAR_STAMP="off", **(env or {})))
    seconds = time.perf_counter() - start
    context.loads.append(load_average())
    if done.returncode != 0:
        tail = "".join(log.read_text().splitlines(keepends=True)[-15:])
        raise RuntimeError(f"{' '.join(command[1:])} exited with {done.returncode} "
                           f"(log {log}):\n{tail}")
    print(f"  {script} {' '.join(arguments)}: {seconds:.1f} s", flush=True)
    return seconds


def shown(script, arguments):
    """The command as a user types it (without the work folder's --out)."""
    return " ".join(["python", script, *arguments])


# ------------------------------------------------------------------ jobs
def job_shear(context):
    """packing.png and stress_strain.png from examples/shear.py; its cold and warm times."""
    script = "examples/shear.py"
    arguments = (["--n", "64", "--max-strain", "0.02", "--step", "2e-3"] if context.quick
                 else [])
    out = context.work / "shear"
    tables = {}
    if context.quick:
        seconds = run(context, script, arguments + ["--no-progress"], out)
    else:
        # cold: an empty numba cache (NUMBA_CACHE_DIR), so every kernel compiles, as on a
        # first run after installing; warm: the same cache, now filled
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            cold = run(context, script, arguments + ["--no-progress"], out,
                       env={"NUMBA_CACHE_DIR": cache}, log_name="shear-cold")
            seconds = run(context, script, arguments + ["--no-progress"], out,
                          env={"NUMBA_CACHE_DIR": cache}, log_name="shear-warm")
        tables["shear-timing"] = (
            f"`{shown(script, arguments)}` takes {cold:.0f} s on its first run (an empty "
            f"numba cache: every kernel it uses is compiled, then cached) and {seconds:.0f} s "
            "on every later run (wall times, including Python's start and the imports).\n\n"
            + stamp_line(context, cold + seconds, [shown(script, arguments)]))
    pictures = {"packing.png": out / "packing.png", "stress_strain.png": out / "stress_strain.png"}
    return pictures, tables, [shown(script, arguments)]


def job_jamming(context):
    """scaling_N1024.png and the jamming-scaling table from examples/jamming_scaling.py."""
    script = "examples/jamming_scaling.py"
    sizes = [64] if context.quick else [256, 1024]
    arguments = ["--n", *map(str, sizes), "--packings", "2" if context.quick else "10"]
    out = context.work / "jamming"
    seconds = run(context, script, arguments + ["--no-progress"], out)
    summary = json.loads((out / "summary.json").read_text())
    lines = ["| N    | alpha | phi_J (mean ± std) | p ~ dphi^a | E/N ~ dphi^b "
             "| Z - Z_iso ~ dphi^c |",
             "|------|-------|-----------------|------------|--------------|"
             "--------------------|",
             "| published (O'Hern et al. 2003) | | ~0.84 | alpha - 1 | alpha | 0.5 |"]
    for s in summary:
        e = s["exponents"]
        lines.append(f"| {s['n']:<4} | {s['alpha']:<5g} | {s['phi_J_mean']:.4f} ± "
                     f"{s['phi_J_std']:.4f} | {e['pressure']:.3f} | {e['energy_per_disc']:.3f} "
                     f"| {e['dZ']:.3f} |")
    table = "\n".join(lines) + "\n\n" + stamp_line(context, seconds, [shown(script, arguments)])
    rows = conformance.read_csv(out / "rows.csv")
    conform(context, conformance.rows_jamming(
        summary, {n: [r for r in rows if int(r["n"]) == n] for n in sizes}),
        [shown(script, arguments)])
    pictures = {"scaling_N1024.png": out / f"scaling_N{sizes[-1]}.png"}
    return pictures, {"jamming": table}, [shown(script, arguments)]


def job_vdos(context):
    """vdos_N1024.png and the moduli table from examples/vdos.py at N = 1024 and 256."""
    script = "examples/vdos.py"
    runs = ([("small", ["--n", "64", "--packings", "2"])] if context.quick
            else [("large", ["--n", "1024", "--packings", "8"]), ("small", [])])
    summaries, seconds, commands = {}, {}, []
    for name, arguments in runs:
        out = context.work / f"vdos-{name}"
        seconds[name] = run(context, script, arguments, out)
        summaries[name] = json.loads((out / "summary.json").read_text())
        commands.append(shown(script, arguments))
    order = [name for name, _ in runs]
    header = " | ".join(f"N = {summaries[n]['n']}, {summaries[n]['packings']} packings"
                        for n in order)
    lines = [f"| quantity | {header} | published (O'Hern et al. 2003) |",
             "|---|" + "---:|" * len(order) + "---:|"]
    rows = [("G (simple shear, C66)", "G", "1/2"),
            ("G (mean of simple and pure shear)", "G_mean", "1/2"),
            ("B", "B", "0"),
            ("G/B, direct fit", "G_over_B", "1/2"),
            ("p", "pressure", "1")]
    for label, key, published in rows:
        values = " | ".join(f"{summaries[n]['fits'][key]['exponent']:.2f}" for n in order)
        lines.append(f"| {label} | {values} | {published} |")
    lo, hi = summaries[order[0]]["fit_range"]
    text = (f"Exponents in dphi = phi - phi_J, fitted for p in [{lo:g}, {hi:g}]:\n\n"
            + "\n".join(lines) + "\n\n"
            + stamp_line(context, sum(seconds.values()),
                         [(c, seconds[n]) for c, n in zip(commands, order)]))
    large = summaries[order[0]]
    omega_lines = ["| p | phi - phi_J | omega* [95 %] | modes below omega* | of which "
                   f"participation < {large.get('localised_threshold', 0.1):g} |",
                   "|---:|---:|---|---:|---:|"]
    for r in large.get("omega_star", []):
        band = (f" [{r['interval'][0]:.4f}, {r['interval'][1]:.4f}]" if r["interval"] else "")
        omega_lines.append(f"| {r['pressure']:.1e} | {r['dphi']:.2e} | {r['omega_star']:.4f}"
                           f"{band} | {r['modes_below']} | {r['localised_below']} |")
    fit = large.get("omega_star_fit")
    omega_text = (f"N = {large['n']}, {large['packings']} packings, spectra pooled:\n\n"
                  + "\n".join(omega_lines) + "\n\n"
                  + (f"omega* ~ dphi^{fit['exponent']:.3f} (95 % {fit['interval'][0]:.3f} to "
                     f"{fit['interval'][1]:.3f}) for p in [{lo:g}, {hi:g}]; Silbert, Liu and "
                     "Nagel: 1/2.\n\n" if fit else "")
                  + stamp_line(context, seconds[order[0]], [commands[0]]))
    conform(context, conformance.rows_vdos(
        summaries[order[0]], conformance.read_csv(context.work / f"vdos-{order[0]}"
                                                  / "moduli.csv")), [commands[0]])
    pictures = {"vdos_N1024.png": context.work / f"vdos-{order[0]}"
                / f"vdos_N{summaries[order[0]]['n']}.png"}
    return pictures, {"moduli": text, "omega_star": omega_text}, commands


def job_phi_j(context):
    """phi_j_distribution.png and its table from examples/phi_j_distribution.py (one worker)."""
    script = "examples/phi_j_distribution.py"
    arguments = (["--seeds", "4", "--sizes", "16", "32"] if context.quick
                 else ["--seeds", "100", "--sizes", "32", "64", "128", "256"]) + ["--workers", "1"]
    out = context.work / "phi_j"
    seconds = run(context, script, arguments, out)
    fit = json.loads((out / "summary.json").read_text())
    lines = ["| N | packings | mean phi_J | width of phi_J (std) |", "|---:|---:|---:|---:|"]
    for n, count, mean, width in zip(fit["sizes"], fit["packings"], fit["means"], fit["widths"]):
        lines.append(f"| {n} | {count} | {mean:.4f} | {width:.4f} |")
    text = ("\n".join(lines) + "\n\n"
            + f"The width falls as $N^{{-\\Omega}}$ with $\\Omega = {fit['omega']:.2f} \\pm "
              f"{fit['omega_se']:.2f}$ (the standard error of the weighted fit drawn in the "
              "figure; O'Hern et al.: about 0.55).\n\n"
            + stamp_line(context, seconds, [shown(script, arguments)]))
    conform(context, conformance.rows_phi_j(fit), [shown(script, arguments)])
    return ({"phi_j_distribution.png": out / "phi_j_distribution.png"}, {"phi_j": text},
            [shown(script, arguments)])


def job_bad_apples(context):
    """bad_apples.png and its table from examples/bad_apples.py (verdicts of fixed-shape and
    free-cell packings over N and p; the excess contacts)."""
    script = "examples/bad_apples.py"
    arguments = (["--quick"] if context.quick
                 else ["--sizes", "16", "32", "64", "128", "256", "512", "1024", "--seeds", "100"])
    out = context.work / "bad_apples"
    seconds = run(context, script, arguments, out)
    summary = json.loads((out / "summary.json").read_text())
    text = summary["markdown"] + "\n\n" + stamp_line(context, seconds,
                                                      [shown(script, arguments)])
    conform(context, conformance.rows_bad_apples(summary), [shown(script, arguments)])
    return ({"bad_apples.png": out / "bad_apples.png"}, {"bad_apples": text},
            [shown(script, arguments)])


def job_friction(context):
    """friction.png and its table from examples/friction.py (mu = tau / p and phi in steady
    AQS at fixed pressure, N = 1024, p = 1e-3 and 1e-4)."""
    script = "examples/friction.py"
    arguments = ["--quick"] if context.quick else ["--seeds", "2"]
    out = context.work / "friction"
    seconds = run(context, script, arguments + ["--no-progress"], out)
    summary = json.loads((out / "summary.json").read_text())
    text = summary["markdown"] + "\n\n" + stamp_line(context, seconds,
                                                      [shown(script, arguments)])
    conform(context, conformance.rows_friction(summary), [shown(script, arguments)])
    return ({"friction.png": out / "friction.png"}, {"friction": text},
            [shown(script, arguments)])


MEMORY_RUNS = [
    ("n256", ["--sizes", "256", "--packings", "4", "--amplitudes", "0.06", "0.07", "0.08",
              "0.1", "--step", "0.005", "--cycles", "20"]),
    ("n1024", ["--sizes", "1024", "--packings", "2", "--amplitudes", "0.04", "0.06", "0.08",
               "--step", "0.005", "--cycles", "20"]),
    ("half-step", ["--sizes", "256", "--packings", "4", "--amplitudes", "0.06",
                   "--step", "0.0025", "--cycles", "20"]),
    ("n1024-small", ["--sizes", "1024", "--packings", "4", "--amplitudes", "0.02", "0.03",
                     "--step", "0.005", "--cycles", "40"]),
]


def job_memory(context):
    """memory.png and its table from examples/memory.py (cyclic simple shear at fixed pressure:
    limit cycles and the stroboscopic MSD over amplitudes; one amplitude with a halved step)."""
    script = "examples/memory.py"
    runs = [("quick", ["--quick"])] if context.quick else MEMORY_RUNS
    parts, seconds, commands, summaries = [], 0.0, [], []
    for name, arguments in runs:
        out = context.work / f"memory-{name}"
        seconds += run(context, script, arguments, out)
        summary = json.loads((out / "summary.json").read_text())
        parts.append(summary["markdown"])
        summaries.append(summary)
        commands.append(shown(script, arguments))
    text = "\n\n".join(parts) + "\n\n" + stamp_line(context, seconds, commands)
    conform(context, conformance.rows_memory(summaries), commands)
    first = context.work / f"memory-{runs[0][0]}"
    return {"memory.png": first / "memory.png"}, {"memory": text}, commands


def job_polydisperse(context):
    """The conformance rows of log-normal discs (polydispersity 0.2) from
    examples/jamming_scaling.py: phi_J and the jamming exponents."""
    script = "examples/jamming_scaling.py"
    sizes = ["64"] if context.quick else ["256", "1024"]
    arguments = ["--n", *sizes, "--packings", "2" if context.quick else "10", "--sizes",
                 "lognormal", "--polydispersity", "0.2"]
    out = context.work / "polydisperse"
    run(context, script, arguments + ["--no-progress"], out)
    summary = json.loads((out / "summary.json").read_text())
    conform(context, conformance.rows_polydisperse(summary), [shown(script, arguments)])
    return {}, {}, [shown(script, arguments)]


def job_quasi_localised(context):
    """quasi_localised.png and its table from examples/quasi_localised.py (the modes below the
    lowest phonon of many small packings, their cumulative count and participation)."""
    script = "examples/quasi_localised.py"
    arguments = (["--quick"] if context.quick else
                 ["--sizes", "64", "128", "256", "512", "--packings", "3000", "1500", "800",
                  "300"])
    out = context.work / "quasi_localised"
    seconds = run(context, script, arguments, out)
    summary = json.loads((out / "summary.json").read_text())
    text = summary["markdown"] + "\n\n" + stamp_line(context, seconds,
                                                      [shown(script, arguments)])
    conform(context, conformance.rows_quasi_localised(summary), [shown(script, arguments)])
    return ({"quasi_localised.png": out / "quasi_localised.png"}, {"quasi_localised": text},
            [shown(script, arguments)])


def job_deep_jamming(context):
    """deep_jamming.png and its table from examples/deep_jamming.py (fixed-shape packings from
    p = 1e-2 to 1e-12, double-double below the double floor)."""
    script = "examples/deep_jamming.py"
    arguments = ["--quick"] if context.quick else ["--n", "64", "256", "1024", "--packings",
                                                   "4"]
    out = context.work / "deep_jamming"
    seconds = run(context, script, arguments + ["--no-progress"], out)
    summary = json.loads((out / "summary.json").read_text())
    text = summary["markdown"] + "\n\n" + stamp_line(context, seconds,
                                                      [shown(script, arguments)])
    conform(context, conformance.rows_deep_jamming(summary), [shown(script, arguments)])
    return ({"deep_jamming.png": out / "deep_jamming.png"}, {"deep_jamming": text},
            [shown(script, arguments)])


def job_forces(context):
    """forces_and_gaps.png and its table from examples/forces_and_gaps.py (the weak-force and
    gap exponents, bucklers apart and in)."""
    script = "examples/forces_and_gaps.py"
    arguments = ["--quick"] if context.quick else ["--sizes", "256", "1024", "--packings",
                                                   "200", "40"]
    out = context.work / "forces"
    seconds = run(context, script, arguments, out)
    summary = json.loads((out / "summary.json").read_text())
    text = summary["markdown"] + "\n\n" + stamp_line(context, seconds,
                                                      [shown(script, arguments)])
    conform(context, conformance.rows_forces(summary), [shown(script, arguments)])
    return ({"forces_and_gaps.png": out / "forces_and_gaps.png"}, {"forces": text},
            [shown(script, arguments)])


def job_jambashbulk(context):
    """The conformance row of jamBashBulk's own packing (tests/data/jambashbulk): its logged
    energy, stress and contacts, the certificate, and the first contact change in simple
    shear at fixed volume (computed here, in this process; a few seconds)."""
    import ase.io
    import numpy as np
    from ase_granular import GranularCalculator, certify
    from ase_granular.analysis import contact_network, coordination, rattlers
    from ase_granular.shear import first_contact_change

    data = ROOT / "tests" / "data" / "jambashbulk"
    tokens = (data / "logN16~P1e-3~0001.txt").read_text().split()
    log = {"P": float(tokens[3]), "sigma": [float(t) for t in tokens[10:13]],
           "U": float(tokens[13]), "Z": float(tokens[8])}

    def packing():
        atoms = ase.io.read(data / "N16~P1e-3~0001.txt", format="jambashbulk")
        atoms.calc = GranularCalculator(k=1.0, alpha=2.0)
        return atoms

    start = time.perf_counter()
    atoms = packing()
    stress = atoms.get_stress() * atoms.cell.array[2, 2]
    network = contact_network(atoms)
    verdict = certify(atoms, log["P"]).verdict
    change = first_contact_change(packing(), 1e-5, 1e-2, tolerance=1e-9, fmax=1e-14)
    first = 0.5 * (change["strain_before"] + change["strain_after"])
    measured = {"energy": abs(atoms.get_potential_energy() / log["U"] - 1),
                "stress": float(np.abs(stress[[0, 1, 5]] - log["sigma"]).max()),
                "Z": coordination(network, rattlers(network)), "verdict": verdict,
                "first_change": first}
    measured["agrees"] = (measured["energy"] < 1e-12 and measured["stress"] < 1e-15
                          and measured["Z"] == log["Z"] and 5.9352e-4 <= first <= 5.9889e-4)
    command = "python docs/make_figures.py --only jambashbulk"
    conform(context, conformance.rows_jambashbulk(measured), [command])
    print(f"  jamBashBulk's packing: {time.perf_counter() - start:.1f} s", flush=True)
    return {}, {}, [command]


def job_benchmarks(context):
    """time_vs_n.png and time_vs_error.png from the benchmark suite (tables printed, not written)."""
    arguments = ["--smoke"] if context.quick else []
    out = context.work / "benchmarks"
    run(context, "-m benchmarks suite", arguments, out, out_args=["--json", str(out / "suite.json")])
    return ({"time_vs_n.png": out / "time_vs_n.png",
             "time_vs_error.png": out / "time_vs_error.png"}, {},
            [shown("-m benchmarks suite", arguments)])


def job_deep_benchmark(context):
    """deep.png from ``python -m benchmarks deep``: the time to a certified packing against the
    force balance reached, double and double-double (the table is in docs/performance.md)."""
    arguments = ["--smoke"] if context.quick else ["--sizes", "256,1024,4096",
                                                   "--cells", "fixed,free"]
    out = context.work / "deep_benchmark"
    run(context, "-m benchmarks deep", arguments, out, out_args=["--json", str(out / "deep.json")])
    return {"deep.png": out / "deep.png"}, {}, [shown("-m benchmarks deep", arguments)]


JOBS = {"shear": job_shear, "jamming": job_jamming, "vdos": job_vdos, "phi_j": job_phi_j,
        "bad_apples": job_bad_apples, "friction": job_friction, "memory": job_memory,
        "forces": job_forces, "jambashbulk": job_jambashbulk, "polydisperse": job_polydisperse,
        "quasi_localised": job_quasi_localised, "deep_jamming": job_deep_jamming,
        "deep_benchmark": job_deep_benchmark, "benchmarks": job_benchmarks}
DEFAULT_JOBS = ["shear", "jamming", "vdos", "phi_j", "bad_apples", "friction", "memory",
                "forces", "jambashbulk", "polydisperse", "quasi_localised", "deep_jamming"]


# ------------------------------------------------------------------ docs
def wrap_markdown(content, width=76):
    """Fill the paragraphs and quotes of ``content`` to ``width``; tables stay as they are."""
    out = []
    for paragraph in content.strip().split("\n\n"):
        lines = paragraph.splitlines()
        if lines[0].startswith("|"):
            out.append(paragraph)
            continue
        quote = lines[0].startswith(">")
        words = " ".join(line.lstrip("> ").strip() if quote else line.strip()
                         for line in lines)
        # a `code span` stays on one line: its spaces are hidden from the filling
        words = re.sub(r"`[^`]*`", lambda m: m.group(0).replace(" ", "\0"), words)
        prefix = "> " if quote else ""
        out.append(textwrap.fill(words, width, initial_indent=prefix, subsequent_indent=prefix,
                                 break_long_words=False, break_on_hyphens=False)
                   .replace("\0", " "))
    return "\n\n".join(out)


def replace_block(text, name, content):
    """``text`` with the marked block ``name`` replaced by ``content`` (wrapped)."""
    begin, end = BEGIN.format(name=name), END.format(name=name)
    if text.count(begin) != 1 or text.count(end) != 1:
        raise ValueError(f"{WORKFLOWS.name} needs exactly one {begin!r} and one {end!r} "
                         f"line around the {name!r} table; add them")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return f"{head}{begin}\n\n{wrap_markdown(content)}\n\n{end}{tail}"


def list_jobs():
    """Print what makes each picture and table."""
    print("pictures and tables made by this script (python docs/make_figures.py --only NAME):")
    for name, job in JOBS.items():
        extra = "" if name in DEFAULT_JOBS else "  (only with --benchmarks)"
        print(f"  {name}: {job.__doc__}{extra}")
    print("\ntables made by the benchmarks (docs/performance.md, updated by hand):")
    for what, command in BENCHMARK_TABLES:
        print(f"  {what}\n      {command}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="tiny sizes into out/make_figures/quick; docs/ untouched")
    parser.add_argument("--only", nargs="+", choices=list(JOBS), default=None,
                        help="run these jobs only (default: all but benchmarks)")
    parser.add_argument("--benchmarks", action="store_true",
                        help="also rerun the benchmark suite for the performance pictures")
    parser.add_argument("--list", action="store_true", help="list the jobs and exit")
    args = parser.parse_args(argv)
    if args.list:
        list_jobs()
        return 0
    names = args.only or DEFAULT_JOBS + (["benchmarks"] if args.benchmarks else [])
    work = ROOT / "out" / "make_figures" / ("quick" if args.quick else "full")
    work.mkdir(parents=True, exist_ok=True)
    stamp, changed = commit_stamp()
    if changed and not args.quick:
        print(f"make_figures: {', '.join(changed)} differ from the last commit, and a stamp "
              "must name a commit that reproduces its figure: commit first (or use --quick)",
              file=sys.stderr)
        return 2
    context = Context(quick=args.quick, work=work, commit=stamp, machine=machine())
    pictures_to = work if args.quick else DOCS
    print(f"make_figures ({'quick' if args.quick else 'full'}) at {context.commit}: "
          f"{', '.join(names)}", flush=True)

    tables, start = {}, time.perf_counter()
    for name in names:
        print(f"{name}:", flush=True)
        context.loads = []
        try:
            pictures, job_tables, commands = JOBS[name](context)
        except (RuntimeError, OSError, ValueError, KeyError) as error:
            print(f"  {name} failed: {error}", file=sys.stderr, flush=True)
            context.failures.append(name)
            continue
        for target, source in pictures.items():
            stamp_png(source, pictures_to / target,
                      f"ase-granular, {context.commit} · {' ; '.join(commands)}")
            print(f"  wrote {pictures_to / target}", flush=True)
        tables.update(job_tables)

    record = "\n\n".join(f"<!-- {name} -->\n{content}" for name, content in tables.items())
    (work / "tables.md").write_text(record + "\n")
    if tables:
        # quick: a preview in the work folder, which checks the markers all the same
        text = WORKFLOWS.read_text()
        for name, content in tables.items():
            text = replace_block(text, name, content)
        written = work / WORKFLOWS.name if args.quick else WORKFLOWS
        written.write_text(text)
        print(f"  wrote {written.relative_to(ROOT)}: {', '.join(tables)}")
    if context.rows:
        # quick: a preview of the whole table from this run's rows alone
        rows_file = work / "conformance.json" if args.quick else conformance.ROWS_FILE
        if args.quick and rows_file.exists():
            rows_file.unlink()
        rows = conformance.merge(context.rows, rows_file)
        table_file = work / "conformance.md" if args.quick else conformance.TABLE_FILE
        table_file.write_text(conformance.render(rows))
        print(f"  wrote {table_file.relative_to(ROOT)}: {len(context.rows)} rows")
    print(f"tables in {work / 'tables.md'}; {time.perf_counter() - start:.0f} s"
          + (f"; failed: {', '.join(context.failures)}" if context.failures else ""))
    return 1 if context.failures else 0


if __name__ == "__main__":
    sys.exit(main())

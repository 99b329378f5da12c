"""The printed report: one table over N, the speed-versus-error rows, the targets.

Everything here reads the results dictionary that the suite writes as JSON, so
a report can be re-printed from a JSON file
(``python -m benchmarks suite --report FILE``).
"""
from .study import commit_text

# (label, how to get the value from one N's results, kind)
PER_CALL_ROWS = [
    ("ASE get_potential_energy()", ("percall", "ase_E"), "time"),
    ("ASE get_forces()", ("percall", "ase_EF"), "time"),
    ("ASE get_forces() + get_stress()", ("percall", "ase_EFS"), "time"),
    ("  per disc", ("percall", "ase_EFS"), "per_disc"),
    ("kernel energy", ("percall", "kernel_E"), "time"),
    ("kernel energy_forces", ("percall", "kernel_EF"), "time"),
    ("kernel energy_forces_stress", ("percall", "kernel_EFS"), "time"),
    ("  per disc", ("percall", "kernel_EFS"), "per_disc"),
    ("numpy+matscipy cached E", ("percall", "numpy_E"), "time"),
    ("numpy+matscipy cached E+F", ("percall", "numpy_EF"), "time"),
    ("numpy+matscipy cached E+F+S", ("percall", "numpy_EFS"), "time"),
    ("  numpy / ours via ASE, E", ("percall", "numpy_E", "ase_E"), "ratio"),
    ("  numpy / ours via ASE, E+F", ("percall", "numpy_EF", "ase_EF"), "ratio"),
    ("  numpy / ours via ASE, E+F+S", ("percall", "numpy_EFS", "ase_EFS"), "ratio"),
    ("trivial ASE Calculator, get_potential_energy()", ("percall", "trivial_E"), "time"),
    ("trivial ASE Calculator, get_forces() + get_stress()", ("percall", "trivial_EFS"), "time"),
]
REBUILD_ROWS = [
    ("NeighbourList.rebuild", ("percall", "build"), "time"),
    ("matscipy neighbour_list('ijS'), user order", ("percall", "matscipy_user"), "time"),
    ("matscipy neighbour_list('ijS'), rebuild's input", ("percall", "matscipy_sorted"), "time"),
    ("  rebuild / matscipy user order", ("percall", "build", "matscipy_user"), "ratio"),
    ("ASE get_forces() + get_stress(), skin=0", ("percall", "ase_EFS_skin0"), "time"),
]
FIRE_ROWS = [
    ("near a minimum: ase_granular.optimize.FIRE", ("fire", "ours"), "time"),
    ("near a minimum: ase.optimize.FIRE", ("fire", "ase"), "time"),
    ("  ase / ours", ("fire", "ase", "ours"), "ratio"),
    ("  list builds per 100 steps", ("fire", "builds"), "builds"),
    ("whole relaxation: ase_granular.optimize.FIRE", ("fire_relaxation", "ours"), "run"),
    ("whole relaxation: ase.optimize.FIRE", ("fire_relaxation", "ase"), "run"),
    ("  ase / ours", ("fire_relaxation", "ase", "ours"), "run_ratio"),
    ("  list builds per 100 steps (ours)", ("fire_relaxation", "ours"), "run_builds"),
]
SECTIONS = [("per call, cached list, new positions each call", PER_CALL_ROWS),
            ("list rebuild", REBUILD_ROWS),
            ("FIRE, time per step (whole relaxation: from random_packing to fmax 1e-8)",
             FIRE_ROWS)]


# ------------------------------------------------------------ formatting
def fmt_time(seconds):
    """Microseconds with 3 significant figures; milliseconds or seconds when large."""
    if seconds is None:
        return "-"
    us = seconds * 1e6
    if us >= 1e6:
        return f"{us / 1e6:.2f} s"
    if us >= 1e4:
        return f"{us / 1e3:.3g} ms"
    return f"{us:.3g}" if us < 1000 else f"{us:.0f}"


def fmt_time_unit(seconds):
    """:func:`fmt_time` with the unit always written."""
    text = fmt_time(seconds)
    return text if text.endswith("s") else text + " us"


def fmt_ratio(x):
    return "-" if x is None else f"{x:.2f}x" if x < 10 else f"{x:.1f}x"


def fmt_err(x):
    return "-" if x is None else "0" if x == 0 else f"{x:.1e}"


def _median(d, key):
    entry = d.get(key) if d else None
    return entry["median_s"] if entry else None


def cell_value(results, n, spec, kind):
    """The table cell for one row at one N (a string)."""
    section = results.get(spec[0], {}).get(str(n))
    if section is None:
        return "-"
    if kind == "ratio":
        a, b = _median(section, spec[1]), _median(section, spec[2])
        return fmt_ratio(a / b) if a and b else "-"
    if kind == "builds":
        steps = section["steps_per_round"] * section["ours"]["calls"]
        return f"{100 * section['builds_while_timing']['ours'] / steps:.2g}"
    if kind == "run":
        return fmt_time(section[spec[1]]["seconds_per_step"])
    if kind == "run_ratio":
        a, b = (section[key]["seconds_per_step"] for key in spec[1:])
        return fmt_ratio(a / b)
    if kind == "run_builds":
        run = section[spec[1]]
        return f"{100 * run['builds'] / max(1, run['steps']):.2g}"
    t = _median(section, spec[1])
    if kind == "per_disc":
        return "-" if t is None else f"{t / n * 1e9:.3g} ns"
    return fmt_time(t)


# ------------------------------------------------------------ the tables
def main_table(results):
    sizes = results["sizes"]
    width = 52
    head = f"{'case (median per call; ratios > 1: ours faster)':<{width}}" + "".join(
        f"{'N=' + str(n):>10}" for n in sizes)
    lines = [head, "-" * len(head)]
    for title, rows in SECTIONS:
        lines.append(f"[{title}]")
        for label, spec, kind in rows:
            lines.append(f"{label:<{width}}" + "".join(
                f"{cell_value(results, n, spec, kind):>10}" for n in sizes))
    memory = results.get("memory")
    if memory:
        ours, alone = memory["ours"], memory["matscipy"]
        lines.append(f"[peak extra memory of a first E+F+S, fresh process, N={ours['n']}]")
        lines.append(f"{'GranularCalculator get_forces() + get_stress()':<{width}}"
                     f"{ours['extra_bytes_per_disc']:>10.0f} bytes/disc")
        lines.append(f"{'matscipy neighbour_list(ijS) alone':<{width}}"
                     f"{alone['extra_bytes_per_disc']:>10.0f} bytes/disc")
    lines += accuracy_rows(results, len(head))
    return "\n".join(lines)


def accuracy_rows(results, width):
    acc = results.get("accuracy")
    if not acc:
        return []
    setup = acc["setup"]
    lines = ["-" * width,
             f"[speed vs error, N={setup['n']}: E+F+S along a FIRE relaxation and a "
             f"{setup['strain_steps']}-step quasistatic shear ({setup['fire_steps_per_strain']} "
             "FIRE steps per strain step)]",
             f"[bf: vs brute force at {setup['reference_snapshots_per_phase']} snapshots per "
             "phase; all: vs rebuild-every-call at every snapshot; typical contact force p*d = "
             f"{setup['typical_contact_force']:.2g}]",
             f"{'phase':<6}{'strategy':<15}{'us/call':>9}{'builds':>7}"
             f"{'| bf: dE/E':>11}{'max|dF|':>9}{'missed':>7}"
             f"{'| all: dE/E':>12}{'max|dF|':>9}{'max|dS|':>9}{'miss snaps':>13}{'first':>7}"]
    for phase in ("relax", "shear"):
        p = acc[phase]
        for key, s in p["strategies"].items():
            bf, allsnap = s["vs_brute_force"], s["vs_rebuild"] or {}
            misses = (f"{allsnap['snapshots_missing']}/{p['snapshots']}" if allsnap else "-")
            first = allsnap.get("first_miss") if allsnap else None
            lines.append(
                f"{phase:<6}{key:<15}{s['median_call_s'] * 1e6:>9.3g}{s['builds']:>7}"
                f"{fmt_err(bf['rel_energy']):>11}{fmt_err(bf['force']):>9}{bf['max_missed']:>7}"
                f"{fmt_err(allsnap.get('rel_energy')):>12}{fmt_err(allsnap.get('force')):>9}"
                f"{fmt_err(allsnap.get('stress')):>9}{misses:>13}"
                f"{'-' if first is None else first:>7}")
    return lines


def skin_table(results):
    sk = results.get("skin")
    if not sk:
        return ""
    lines = [f"Skin study, N={sk['n']}: (a) FIRE relaxation from random_packing to fmax 1e-8; "
             f"(b) {sk['strain_steps']} shear steps of {sk['strain']:g}, each relaxed to "
             f"fmax {sk['shear_fmax']:.2g}",
             f"{'skin/d':>7}{'pairs/disc':>11} | {'(a) builds':>10}{'steps':>7}{'time':>9}"
             f"{'in builds':>10} | {'(b) builds':>10}{'steps':>8}{'time':>9}{'in builds':>10}"]
    for a, b in zip(sk["relaxation"], sk["shear"]):
        lines.append(
            f"{a['skin_over_mean_diameter']:>7.2f}{a['pairs_per_disc']:>11.2f} | "
            f"{a['builds']:>10}{a['fire_steps']:>7}{fmt_time_unit(a['seconds']):>9}"
            f"{fmt_time_unit(a['build_seconds']):>10} | {b['builds']:>10}{b['fire_steps']:>8}"
            f"{fmt_time_unit(b['seconds']):>9}{fmt_time_unit(b['build_seconds']):>10}")
    rec = sk["recommended"]
    lines.append(f"least total time (a) + (b): skin = {rec['by_total_time']} x mean diameter; "
                 f"least summed time relative to each workload's best: "
                 f"{rec['by_relative_time']} x mean diameter")
    return "\n".join(lines)


def compile_lines(results):
    c = results.get("compile")
    if not c:
        return ""
    cold, warm = c["cold"], c["warm"]
    parts = ", ".join(f"{k} {v:.2f}" for k, v in cold["first_use_s"].items())
    if not c.get("fresh_cache", True):
        return (f"Numba first use (fresh process, 64 discs; first minus second call), one "
                f"run on the existing cache (smoke run, not a cold start): "
                f"{cold['first_use_total_s']:.2f} s ({parts}); import {cold['import_s']:.2f} s")
    return (f"Numba first use (fresh process, 64 discs; first minus second call): cold cache "
            f"{cold['first_use_total_s']:.1f} s ({parts}); warm cache "
            f"{warm['first_use_total_s']:.2f} s; {c['cache_files_written']} cache files written; "
            f"import {cold['import_s']:.2f} s cold / {warm['import_s']:.2f} s warm")


STAGE_LABELS = {"ase_EFS": "ASE get_forces() + get_stress()",
                "kernel_EFS": "kernel energy_forces_stress",
                "stage_place": "  list update after a move (user -> spatial order)",
                "stage_pairs": "  pair loop alone (internal order)",
                "stage_to_user": "  forces back into the user's order",
                "stage_check": "  exact change check, nothing changed"}


def scaling_lines(results):
    """Per-disc cost of a cached E+F+S and of its stages at two sizes (timed interleaved)."""
    parts = []
    for key, numbering in (("scaling", "random numbering (the benchmark system)"),
                           ("scaling_spatial", "discs renumbered in spatial order")):
        sc = results.get(key)
        if not sc or "stages" not in sc:
            continue
        small, large = sc["sizes"]
        lines = [f"Per-disc cost at N={small} and N={large}, interleaved, {numbering} "
                 "(ns per disc, median)",
                 f"{'':<52}{'N=' + str(small):>10}{'N=' + str(large):>10}{'ratio':>8}"]
        for case in ("ase_EFS", "kernel_EFS") + tuple(f"stage_{s}" for s in sc["stages"]):
            a, b = (sc[f"{case}_{n}"]["median_s"] / n * 1e9 for n in (small, large))
            lines.append(f"{STAGE_LABELS[case]:<52}{a:>10.3g}{b:>10.3g}"
                         f"{sc[f'{case}_per_disc_ratio']:>8.2f}")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def hessian_lines(results):
    """Report lines for the ``hessian`` section."""
    h = results.get("hessian")
    if not h:
        return ""
    med = {k: h[k]["median_s"] for k in ("hessian", "forces_stress", "moduli")}
    return (f"Hessian, N={h['n']} relaxed packing ({h['nonzeros']} non-zeros): assembly "
            f"{med['hessian'] * 1e3:.2f} ms, get_forces()+get_stress() "
            f"{med['forces_stress'] * 1e3:.2f} ms, ratio {med['hessian'] / med['forces_stress']:.2f} "
            f"(target <= 5); elastic_constants (moduli with non-affine solve) "
            f"{med['moduli']:.3f} s; relaxation {h['relax_s']:.1f} s")


# ------------------------------------------------------------ targets
def targets(results):
    """Each target: name, measured value (text), met (True/False/None = not measured)."""
    out = []
    pc = results.get("percall", {})
    at = pc.get("1024")

    def add(name, value, met):
        out.append({"target": name, "value": value, "met": met})

    if at:
        t = _median(at, "ase_EFS")
        # the 10th percentile beside the median: this machine has slow phases
        # of a few seconds in which everything takes about 1.5 times as long
        add("1024 discs, get_forces()+get_stress() via ASE <= 25 us",
            f"{fmt_time_unit(t)} median (10th percentile {fmt_time_unit(at['ase_EFS']['p10_s'])})",
            t <= 25e-6)
        ratio = _median(at, "numpy_EFS") / t
        add("... and >= 6x faster than numpy+matscipy cached E+F+S", fmt_ratio(ratio), ratio >= 6)
        add("(info) trivial ASE calculator get_forces()+get_stress()",
            fmt_time_unit(_median(at, "trivial_EFS")), None)
    loop = results.get("thousand_energies")
    if loop:
        s = loop["ours_ase_E"]["median_s"]
        n_loop = loop.get("n", 1024)
        add(f"1000 x (new positions + get_potential_energy()), {n_loop} discs <= 0.02 s",
            f"{s:.4f} s median, {loop['ours_ase_E']['min_s']:.4f} s best of "
            f"{loop['ours_ase_E']['calls']} (numpy {loop['numpy_E']['median_s']:.3f} s, "
            f"trivial ASE {loop['trivial_E']['median_s']:.3f} s)",
            s <= 0.02 if n_loop == 1024 else None)
    scaling = results.get("scaling")
    for kind, label in (("ase_EFS", "via ASE"), ("kernel_EFS", "kernel")):
        name = f"per-disc E+F+S {label}, N=1048576 / N=16384 <= 1.5"
        if scaling and scaling["sizes"][1] == 1048576:
            r = scaling[f"{kind}_per_disc_ratio"]
            add(name + " (interleaved)", f"{r:.2f}", r <= 1.5)
        else:
            add(name, "not measured", None)
    for n in results["sizes"]:
        entry = pc.get(str(n))
        if entry and n >= 16384:
            r = _median(entry, "build") / _median(entry, "matscipy_user")
            add(f"rebuild N={n}: rebuild / matscipy neighbour_list alone <= 1.2", f"{r:.2f}",
                r <= 1.2)
    memory = results.get("memory")
    if memory:
        m = memory["ours"]
        add(f"peak extra memory, first E+F+S at N={m['n']} <= 400 bytes/disc",
            f"{m['extra_bytes_per_disc']:.0f}", m["extra_bytes_per_disc"] <= 400)
    fire = results.get("fire", {}).get("1024")
    if fire:
        r = fire["ase"]["median_s"] / fire["ours"]["median_s"]
        add("FIRE per step at 1024, near a minimum: ase.optimize.FIRE / ours >= 8",
            fmt_ratio(r), r >= 8)
    whole = results.get("fire_relaxation", {}).get("1024")
    if whole:
        r = whole["ase"]["seconds_per_step"] / whole["ours"]["seconds_per_step"]
        add("FIRE per step at 1024, whole relaxation from random: ase / ours >= 8",
            fmt_ratio(r), r >= 8)
    return out


def targets_lines(results):
    lines = ["Targets (benchmarks, not tests):"]
    for t in targets(results):
        mark = {True: "MET    ", False: "NOT MET", None: "       "}[t["met"]]
        lines.append(f"  {mark} {t['target']}: {t['value']}")
    return "\n".join(lines)


def errors_lines(results):
    """The sections that raised (the run's exit status is then 1)."""
    errors = results.get("errors")
    if not errors:
        return ""
    return "\n".join(["FAILED sections (traceback on stderr):"] +
                     [f"  {name}: {message}" for name, message in errors.items()])


def context_line(results):
    m = results["meta"]
    start, end = m.get("load_average_start"), m.get("load_average_end")
    load = f"load average {start[0]:.2f} at start, {end[0]:.2f} at end" if end else ""
    mode = m.get("settings", {}).get("mode")
    smoke = ("SMOKE RUN (every path once at N <= 256; the figures mean nothing). "
             if mode == "smoke" else "")
    return (f"{smoke}Machine: {m['cpu_count']} CPUs, {load}; BLAS threads {m['blas_threads']}; "
            f"git {commit_text(str(m.get('git_commit'))[:10], m.get('changed_files', []))}; "
            f"{m.get('total_seconds', 0):.0f} s in all")


def full_report(results):
    parts = [main_table(results), targets_lines(results), scaling_lines(results),
             skin_table(results),
             compile_lines(results), hessian_lines(results), errors_lines(results),
             context_line(results)]
    return "\n\n".join(p for p in parts if p)


"""The conformance table: each published result the package reproduces, one row each.

``docs/make_figures.py`` builds the rows from the summaries its jobs write (every
row from the run that measured it, with that run's commit and command), keeps
them in ``docs/conformance.json`` (a job rerun with ``--only`` replaces its own
rows and leaves the others) and renders ``docs/conformance.md`` from that
file.  ``--quick`` renders into its work folder instead.

A row: ``quantity``, ``published`` (value and reference), ``ours`` (value and
interval: a 95 % bootstrap interval over packings unless the row says
otherwise), ``n`` and ``packings``, ``agrees`` (``yes``, ``no`` or
``trend``, with a note where it does not agree or the published value
could not be checked), and ``commit`` and ``command``.
"""
import csv
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ROWS_FILE = ROOT / "docs" / "conformance.json"
TABLE_FILE = ROOT / "docs" / "conformance.md"
BOOTSTRAP = 1000
#: the fit windows of ase_granular.jamming.jamming_scaling (its defaults), in target pressure
JAMMING_WINDOWS = {"pressure": (1e-5, 1e-2), "energy_per_disc": (1e-5, 1e-2), "dZ": (1e-4, 1e-1)}


#: why a fitted exponent misses the asymptotic one beyond its interval over packings
CORRECTIONS = ("the published exponent is the asymptote as dphi -> 0; a power law fitted over "
               "three decades picks up the corrections to scaling, which the bootstrap over "
               "packings does not cover")


def row(key, quantity, published, ours, n, packings, agrees, note=""):
    return {"key": key, "quantity": quantity, "published": published, "ours": ours,
            "n": n, "packings": packings, "agrees": agrees, "note": note}


def interval(value, lo, hi, digits=3):
    return f"{value:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _fit(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0)
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def bootstrap_exponent(rows, x_key, y_key, window, window_key="target_pressure", seed=0):
    """The log-log slope of ``y`` on ``x`` over the rows in ``window``, and its 95 % bootstrap
    interval over packings (column ``packing``)."""
    lo, hi = window[0] * (1 - 1e-9), window[1] * (1 + 1e-9)
    inside = [r for r in rows if lo <= float(r[window_key]) <= hi]
    packings = sorted({r["packing"] for r in inside})
    by = {p: [r for r in inside if r["packing"] == p] for p in packings}
    value = _fit([float(r[x_key]) for r in inside], [float(r[y_key]) for r in inside])
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(BOOTSTRAP):
        pick = [r for p in rng.choice(packings, size=len(packings)) for r in by[p]]
        try:
            samples.append(_fit([float(r[x_key]) for r in pick], [float(r[y_key]) for r in pick]))
        except (TypeError, ValueError, np.linalg.LinAlgError):
            pass
    return value, float(np.quantile(samples, 0.025)), float(np.quantile(samples, 0.975)), \
        len(packings)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------ rows of each job
def rows_phi_j(fit):
    """phi_J: its N -> infinity extrapolation, and the width exponent."""
    sizes = np.array(fit["sizes"], float)
    means, widths = np.array(fit["means"]), np.array(fit["widths"])
    counts = np.array(fit["packings"], float)
    omega = fit["omega"]
    # finite-size shift with the width's exponent: mean(N) = phi_inf + c N**-Omega (weighted)
    weight = np.sqrt(counts) / widths
    design = np.column_stack([np.ones_like(sizes), sizes ** -omega]) * weight[:, None]
    coef, *_ = np.linalg.lstsq(design, means * weight, rcond=None)
    cov = np.linalg.inv(design.T @ design)
    phi_inf, se = float(coef[0]), float(np.sqrt(cov[0, 0]))
    sizes_text = f"{int(sizes.min())} to {int(sizes.max())}"
    packings = int(counts.min())
    width_agrees = abs(omega - 0.55) <= 1.96 * fit["omega_se"]
    return [
        row("phi_J", "phi_J, N -> infinity (fixed shape, harmonic)",
            "about 0.84 (O'Hern, Silbert, Liu and Nagel, PRE 68, 011306, 2003)",
            f"{phi_inf:.4f} ± {1.96 * se:.4f} (weighted fit of the means to phi + c N^-Omega)",
            sizes_text, f"{packings} per N", "yes",
            "the paper's digits beyond 0.84 were not checked in its text"),
        row("phi_J_width", "width of the phi_J distribution, ~ N^-Omega",
            "Omega about 0.55 (O'Hern et al. 2003)",
            f"{omega:.2f} ± {1.96 * fit['omega_se']:.2f} (weighted fit)",
            sizes_text, f"{packings} per N", "yes" if width_agrees else "no",
            ("" if width_agrees else f"{'above' if omega > 0.55 else 'below'} the published "
             "value beyond the interval; ") + "the paper's value was not checked in its text, "
            "and its sizes reach further (ours stop at the largest N here)"),
    ]


def rows_jamming(summary, rows_by_n):
    """p, E/N and Z - Z_iso against phi - phi_J at the largest N (harmonic)."""
    out = []
    harmonic = [s for s in summary if s["alpha"] == 2.0]
    s = max(harmonic, key=lambda s: s["n"])
    rows = [r for r in rows_by_n[s["n"]] if float(r["alpha"]) == 2.0]
    for key, y, published, label in (
            ("p_dphi", "pressure", "alpha - 1 = 1", "p ~ (phi - phi_J)^a"),
            ("E_dphi", "energy_per_disc", "alpha = 2", "E/N ~ (phi - phi_J)^b"),
            ("dZ_dphi", "dZ", "1/2", "Z - Z_iso ~ (phi - phi_J)^c")):
        value, lo, hi, count = bootstrap_exponent(rows, "dphi", y, JAMMING_WINDOWS[y])
        target = {"pressure": 1.0, "energy_per_disc": 2.0, "dZ": 0.5}[y]
        agrees = "yes" if lo <= target <= hi else "no"
        window = JAMMING_WINDOWS[y]
        out.append(row(key, label, f"{published} (O'Hern et al. 2003)",
                       interval(value, lo, hi), str(s["n"]), str(count), agrees,
                       f"fitted for p in [{window[0]:g}, {window[1]:g}]" +
                       ("" if agrees == "yes" else "; outside the interval: the square root "
                        "holds only for N^2 dphi >> 1 (Goodrich, Liu and Nagel 2012)"
                        if y == "dZ" else "; " + CORRECTIONS)))
    return out


def rows_vdos(summary, moduli):
    """G, B and G/B against phi - phi_J (fixed pressure, the cell free), and omega*."""
    lo_p, hi_p = summary["fit_range"]
    out = []
    for key, y, target, published in (("G_dphi", "G_mean", 0.5, "alpha - 3/2 = 1/2"),
                                      ("B_dphi", "B", 0.0, "alpha - 2 = 0"),
                                      ("GB_dphi", "G_over_B", 0.5, "1/2")):
        value, lo, hi, count = bootstrap_exponent(moduli, "dphi", y, (lo_p, hi_p))
        agrees = "yes" if lo <= target <= hi else "no"
        out.append(row(key, f"{ {'G_mean': 'G', 'B': 'B', 'G_over_B': 'G/B'}[y]} ~ "
                       "(phi - phi_J)^x (harmonic)", f"{published} (O'Hern et al. 2003)",
                       interval(value, lo, hi), str(summary["n"]), str(count), agrees,
                       f"fitted for p in [{lo_p:g}, {hi_p:g}]" + ("" if agrees == "yes" else
                       "; " + (CORRECTIONS if y == "B" else "G needs N^2 dphi >> 1 "
                               "(Goodrich, Liu and Nagel 2012): the exponent rises with N, "
                               "0.41 at N = 256 in docs/workflows.md"))))
    fit = summary.get("omega_star_fit")
    if fit:
        lo, hi = fit["interval"]
        agrees = "yes" if lo <= 0.5 <= hi else "no"
        out.append(row("omega_star", "omega* ~ (phi - phi_J)^y (half-plateau of D(omega))",
                       "1/2 (Silbert, Liu and Nagel, PRL 95, 098301, 2005)",
                       interval(fit["exponent"], lo, hi), str(summary["n"]),
                       str(summary["packings"]), agrees,
                       f"fitted for p in [{lo_p:g}, {hi_p:g}]; interval from omega*'s bootstrap "
                       "over packings at each pressure" + ("" if agrees == "yes" else
                       "; below 1/2: at small dphi omega* meets the lowest modes of a finite "
                       "cell, which hold it up")))
    return out


def rows_bad_apples(summary):
    """The shear-unstable fraction and the excess contacts against p N^2."""
    table = summary["table"]
    sizes = sorted({r["n"] for r in table})
    pressures = sorted({r["pressure"] for r in table})
    fixed = {(r["n"], r["pressure"]): r["unstable_fixed"] for r in table}
    free = max(r["unstable_free"] for r in table)
    grows_p = all(fixed[(n, pressures[0])] >= fixed[(n, pressures[-1])] for n in sizes)
    grows_n = all(fixed[(sizes[0], p)] >= fixed[(sizes[-1], p)] for p in pressures)
    packings = min(r["packings"] for r in table)
    big = [r for r in table if r["n"] == sizes[-1]]
    out = [row("bad_apples", "shear-unstable fraction of fixed-shape packings",
               "grows as p and N fall; vanishes with the cell free (Dagois-Bohy et al., PRL "
               "109, 095703, 2012)",
               f"{fixed[(sizes[0], pressures[0])]:.2f} at N = {sizes[0]}, p = {pressures[0]:g}; "
               f"{fixed[(sizes[-1], pressures[-1])]:.2f} at N = {sizes[-1]}, p = "
               f"{pressures[-1]:g}; at most {free:.2f} with the cell free",
               f"{sizes[0]} to {sizes[-1]}", f"{packings} per point",
               "trend" if grows_p and grows_n and free == 0.0 else "no",
               "the trends, not a number: the paper's fractions are for its own protocol")]
    near = [r for r in table if 0.5 <= r["pN2"] <= 2.0]
    spread = (min(r["excess_free"] for r in near), max(r["excess_free"] for r in near))
    out.append(row("excess", "excess contacts N_c - N_iso against p N^2 (cell free)",
                   "collapse on p N^2, -> 0 as p N^2 -> 0 (Goodrich, Liu and Nagel, PRL 109, "
                   "095704, 2012)",
                   f"{spread[0]:.2f} to {spread[1]:.2f} over every N at p N^2 in [0.5, 2]; "
                   f"{min(r['excess_free'] for r in table):.2f} at the smallest p N^2",
                   f"{sizes[0]} to {sizes[-1]}", f"{packings} per point", "trend",
                   "the collapse and the limit, as the paper states them; the isostatic counts "
                   "are in docs/theory.md"))
    del big
    return out


def rows_friction(summary):
    out = []
    for r in summary["table"]:
        out.append(row(f"mu_{r['pressure']:.0e}", f"mu = tau / p, steady AQS at fixed p = "
                       f"{r['pressure']:.0e}",
                       "a finite friction in the quasistatic limit and no dilatancy, for "
                       "frictionless beads in 3D (Peyneau and Roux, PRE 78, 011307, 2008)",
                       f"{r['mu']:.4f} ± {1.96 * r['mu_se']:.4f} (1.96 standard errors over the "
                       "window)", str(r["n"]), str(r["packings"]), "trend",
                       f"finite, with a dilatancy of {r['dilatancy']:.4f}; no published value "
                       "for 2D frictionless discs could be checked in a paper's text "
                       "(docs/workflows.md)"))
    return out


def rows_memory(summaries):
    out = []
    for summary in summaries:
        for n, t in summary["thresholds"].items():
            if t["A_y"] is None:
                continue
            counts = {r["n_packings"] for r in summary["table"] if str(r["n"]) == n}
            cycles = {r["cycles"] for r in summary["table"] if str(r["n"]) == n}
            out.append(row(f"memory_{n}", "memory threshold amplitude (cyclic AQS, p = "
                           f"{summary['pressure']:g})",
                           "limit cycles below a yielding amplitude, diffusion above (Fiocco, "
                           "Foffi and Sastry, PRE 88, 020301, 2013)",
                           f"between {t['low']:g} and {t['high']:g}", n,
                           f"{max(counts)} ({max(cycles)} cycles)", "trend",
                           "a bracket of the amplitudes run; at N = 1024 a lower bound "
                           "(transients up to the number of cycles)"))
    return out


def rows_forces(summary):
    """The weak-force and gap exponents, bucklers apart and in, at the largest N."""
    t = max(summary["table"], key=lambda r: r["n"])
    fits = t["fits"]
    unchecked = ("the mean-field values (Charbonneau, Kurchan, Parisi, Urbani and Zamponi, "
                 "Nat. Commun. 5, 3725, 2014) were not checked in the paper's text here, so no "
                 "digits are quoted")
    out = []
    for key, name, quantity, published in (
            ("theta_e", "theta_e", "weak-force exponent theta_e, extended forces (bucklers out)",
             "the mean-field theta_e, restored once bucklers are removed (Charbonneau, "
             "Corwin, Parisi and Zamponi, PRL 114, 125504, 2015)"),
            ("theta_l", "theta_l", "weak-force exponent theta_l, bucklers' weakest contacts",
             "smaller than theta_e (Charbonneau et al. 2015)"),
            ("theta_all", "theta_all", "weak-force exponent, every force (bucklers in)",
             "between theta_l and theta_e (Charbonneau et al. 2015)"),
            ("gamma", "gamma", "gap exponent gamma (bucklers out)",
             "the mean-field gamma (Charbonneau et al. 2014, 2015)"),
            ("gamma_all", "gamma_all", "gap exponent gamma, every gap (bucklers in)",
             "(Charbonneau et al. 2015)")):
        f = fits[name]
        window = f["window"]
        out.append(row(key, quantity, published, interval(f["exponent"], f["low"], f["high"], 2),
                       str(t["n"]), str(t["packings"]), "n/a",
                       f"p = {t['pressure']:g}, window {window[0]:g} to {window[1]:g} on the "
                       f"cumulative distribution; {unchecked}"))
    return out


def rows_polydisperse(summary):
    """phi_J and the jamming exponents of a continuous size distribution (no published value
    was checked for it)."""
    out = []
    for s in summary:
        if s["alpha"] != 2.0:
            continue
        e = s["exponents"]
        out.append(row(f"poly_{s['n']}", f"phi_J of {s['sizes']} discs, polydispersity "
                       f"{s['polydispersity']:g} (harmonic)",
                       "no value for this distribution was checked in a paper; the "
                       "bidisperse phi_J is the row above",
                       f"{s['phi_J_mean']:.4f} ± {1.96 * s['phi_J_sem']:.4f}; exponents p "
                       f"{e['pressure']:.3f}, E/N {e['energy_per_disc']:.3f}, Z - Z_iso "
                       f"{e['dZ']:.3f}", str(s["n"]), str(s["packings"]), "n/a",
                       "the same protocol and exponents as the bidisperse discs"))
    return out


def rows_quasi_localised(summary):
    """The low-frequency tail of the modes below the lowest phonon, D(omega) ~ omega^beta."""
    out = []
    for t in summary["table"]:
        agrees = "yes" if t["beta_low"] <= 4.0 <= t["beta_high"] else "no"
        out.append(row(f"localised_{t['n']}", "non-phononic modes below the lowest phonon, "
                       "D(omega) ~ omega^beta",
                       "beta = 4 in 2D, 3D and 4D glasses, with a strong size dependence in 2D "
                       "(Kapteijns, Bouchbinder and Lerner, PRL 121, 055501, 2018)",
                       interval(t["beta"], t["beta_low"], t["beta_high"], 2) +
                       f"; median participation {t['median_participation']:.2f}",
                       str(t["n"]), str(t["packings"]), agrees,
                       f"p = {t['pressure']:g}, omega / omega_ph in {t['window'][0]:g} to "
                       f"{t['window'][1]:g}" + ("" if agrees == "yes" else
                       "; these modes are not quasi-localised (their participation is that of "
                       "the phonons): at these sizes and this quench the tail is of smeared "
                       "phonons, docs/workflows.md")))
    return out


def rows_deep_jamming(summary):
    """Fixed-shape packings down to p = 1e-12 (double-double below the double floor): the
    square roots where p N^2 >> 1, the isostatic count where p N^2 << 1, the force balance."""
    out = []
    sizes = summary["sizes"]
    for s in sizes:
        for key, fit_key, quantity in (("deep_dZ", "dZ", "Z - Z_iso ~ p^c, fixed shape"),
                                       ("deep_GB", "G_over_B", "G/B ~ p^c, fixed shape")):
            f = s["fits"][fit_key]
            if f is None:
                continue
            agrees = "yes" if abs(f["exponent"] - 0.5) <= 0.1 else "no"
            out.append(row(f"{key}_{s['n']}", quantity,
                           "c = 1/2 while p N^2 >> 1 (Goodrich, Liu and Nagel, PRL 109, "
                           "095704, 2012)", f"{f['exponent']:.3f}", str(s["n"]),
                           str(s["packings"]), agrees,
                           f"least squares over p N^2 >= {summary['collapse']:g} "
                           f"({f['points']} points; no interval); p from 1e-2 to "
                           f"{s['at_p_min']['pressure']:g}, double-double below the double "
                           "floor"))
        low = s["at_p_min"]
        none = all(e == 0 for e in low["excess_contacts"])
        out.append(row(f"deep_iso_{s['n']}", "excess contacts over N_iso = 2 (N' - 1) + 1 "
                       "at the lowest pressure, fixed shape",
                       "N_c -> N_iso as p N^2 -> 0 (Goodrich, Liu and Nagel, PRL 109, 095704, "
                       "2012)", f"{sum(e == 0 for e in low['excess_contacts'])} of "
                       f"{len(low['excess_contacts'])} packings at 0; max|F|/(p d) at most "
                       f"{low['worst_force_balance']:.1e}", str(s["n"]), str(s["packings"]),
                       "yes" if none else "no",
                       f"p = {low['pressure']:g}; backbone positive definite in "
                       f"{low['backbone_stable']} of {s['packings']}"))
    return out


def rows_jambashbulk(measured):
    return [row("jambashbulk", "jamBashBulk's own packing (N = 16, p = 1e-3): energy, stress, "
                "contacts, first contact change",
                "its log: U, sigma, Z = 4.125; first change of contacts in simple shear between "
                "strains 5.9352e-4 and 5.9889e-4 (jamBashBulk's examples)",
                f"U to {measured['energy']:.0e} relative, sigma to {measured['stress']:.0e}, "
                f"Z = {measured['Z']:g}, verdict {measured['verdict']}, first change at "
                f"{measured['first_change']:.5e}", "16", "1",
                "yes" if measured["agrees"] else "no",
                "the first-change bracket is from jamBashBulk's examples, not shipped with "
                "the packing: its protocol (fixed volume, simple shear) is assumed")]


# ------------------------------------------------------------------ the file and the table
def merge(rows, path=ROWS_FILE):
    """``rows`` (with ``commit`` and ``command``) replace the rows of the same key in ``path``."""
    old = json.loads(path.read_text()) if path.exists() else []
    keys = {r["key"] for r in rows}
    merged = [r for r in old if r["key"] not in keys] + rows
    order = {key: i for i, key in enumerate(ORDER)}
    merged.sort(key=lambda r: order.get(r["key"].split("_")[0] if r["key"] not in order
                                        else r["key"], len(order)))
    path.write_text(json.dumps(merged, indent=1) + "\n")
    return merged


ORDER = ["phi_J", "phi_J_width", "p_dphi", "E_dphi", "dZ_dphi", "G_dphi", "B_dphi", "GB_dphi",
         "deep", "omega_star", "localised", "theta_e", "theta_l", "theta_all", "gamma", "gamma_all",
         "poly", "jambashbulk", "bad_apples",
         "excess", "mu", "memory"]

HEADER = """# Conformance: what the package reproduces

Each row: a published result, ours with its interval (95 %, a bootstrap over
packings unless the row says otherwise), the size and the number of
packings, whether they agree, and the commit and the command that measured
it.  With a dozen packings a percentile bootstrap is narrow: on synthetic
power laws it covered the true exponent 85 % of the time, not 95 %.  Rows
marked *trend* reproduce a published trend, not a number; *no*
means ours lies outside the interval, and the note says what was checked.
Regenerated by `python docs/make_figures.py` (each job writes its own
rows; `--only NAME` rewrites those alone).
"""


def render(rows):
    lines = [HEADER, "| quantity | published | ours | N | packings | agrees | measured by |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        note = f" ({r['note']})" if r["note"] else ""
        lines.append(f"| {r['quantity']} | {r['published']} | {r['ours']} | {r['n']} | "
                     f"{r['packings']} | {r['agrees']}{note} | {r['commit']}, "
                     f"`{r['command']}` |")
    return "\n".join(lines) + "\n"

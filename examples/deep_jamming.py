"""Jammed packings from p = 1e-2 down to 1e-12: excess contacts and G/B below the double floor.

    python examples/deep_jamming.py                      # N = 64, 256; 4 packings; ~3 min
    python examples/deep_jamming.py --n 256 1024 --packings 4
    python examples/deep_jamming.py --quick              # N = 32, 2 packings, to 1e-10

Each packing (harmonic bidisperse discs, fixed cell shape) is jammed at
``--p-max`` and then decompressed down a ladder of pressures, ``--per-decade``
to a decade, to ``--p-min``, each state from the one above it: with
:func:`ase_granular.jam` in double while the pressure is above its double
floor, and with ``precision="double-double"`` below it (the positions'
low parts in ``atoms.arrays["positions_lo"]``; continuation refined by Newton
in double-double).  At every pressure: the excess contacts of the backbone
over the fewest a stable packing of fixed shape has, ``N_c - N_iso``
(``N_iso = 2 (N' - 1) + 1``), and ``Z - Z_iso = 2 (N_c - N_iso) / N'``; the
relaxed moduli ``G / B`` (``G`` the mean of simple and pure shear,
:func:`ase_granular.elastic_constants`); the force balance
``max |F| / (p dbar)``; and the backbone's certificate.

Goodrich, Liu and Nagel (PRL 109, 095704, 2012): ``Z - Z_iso`` and ``G / B``
grow as ``p**(1/2)`` only where there are many excess contacts,
``p N**2 >> 1``; below, the excess contacts fall to none and the moduli to
their finite-size value.  So the square root is fitted over
``p N**2 >= --collapse`` only, and ``(Z - Z_iso) N`` against ``p N**2`` collapses
the sizes.  Writes ``deep_jamming.png`` (the two quantities against ``p``, and
times ``N`` against ``p N**2``), ``rows.csv`` and ``summary.json`` (with the
table in markdown) to ``--out``.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

from ase_granular import GranularCalculator, elastic_constants, jam, random_packing
from ase_granular.analysis import mean_diameter, pressure
from ase_granular.certificate import certify
from ase_granular.cli import ArgumentParser, positive_float, positive_int, run_command
from ase_granular.io import RecordWriter
from ase_granular.jamming import smallest_resolvable_pressure
from ase_granular.optimize.refine import largest_force
from ase_granular.progress import ProgressBar

FTOL = 1e-10          # force tolerance below the double floor, in units of p dbar


def ladder(p_max, p_min, per_decade):
    """The pressures from ``p_max`` down to ``p_min``, ``per_decade`` to a decade."""
    count = int(round(per_decade * np.log10(p_max / p_min))) + 1
    return np.geomspace(p_max, p_min, count)


def decompress(atoms, pressures):
    """Yield ``(p, precision, result)`` down the ladder, each state from the one above."""
    floor = smallest_resolvable_pressure(atoms)
    for p in pressures:
        if p >= 10.0 * floor:
            yield p, "double", jam(atoms, p)
        else:
            yield p, "double-double", jam(atoms, p, precision="double-double", ftol=FTOL)


def measure(atoms, p, precision, result):
    """One row: counts, moduli, force balance and the certificate at pressure ``p``."""
    certificate = certify(atoms, p)
    n_backbone = certificate.n_backbone
    excess = certificate.excess_contacts["fixed"]
    moduli = elastic_constants(atoms, check=False)
    return dict(target_pressure=float(p), pressure=pressure(atoms), precision=precision,
                n_backbone=n_backbone, excess_contacts=int(excess),
                dZ=2.0 * excess / n_backbone,
                G_over_B=moduli.mean_shear_modulus / moduli.bulk_modulus,
                force_balance=largest_force(atoms.get_forces())
                / (p * mean_diameter(atoms)),
                backbone_stable=bool(certificate.backbone is not None
                                     and not certificate.backbone.negative
                                     and not certificate.backbone.zero),
                verdict=certificate.verdict, seconds=result.get("seconds", 0.0))


def fit(rows, key, n, threshold):
    """Exponent and prefactor of ``key ~ p**a`` over the rows with ``p N**2 >= threshold``
    and a positive value; None with fewer than three."""
    use = [r for r in rows if r["target_pressure"] * n ** 2 >= threshold and r[key] > 0]
    if len({r["target_pressure"] for r in use}) < 3:
        return None
    x = np.log([r["target_pressure"] for r in use])
    y = np.log([r[key] for r in use])
    slope, intercept = np.polyfit(x, y, 1)
    return {"exponent": float(slope), "prefactor": float(np.exp(intercept)),
            "points": len(use)}


def plot(rows, sizes, fits, path):
    """Z - Z_iso and G/B against p (ensemble means; a mean of zero excess contacts drawn as
    an open marker at half a contact, a negative mean G left out), and both times N against
    p N^2 (every packing)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ase_granular.plotting import run_stamp, save_figure
    fig, axes = plt.subplots(1, 4, figsize=(16, 4))
    for n in sizes:
        mine = [r for r in rows if r["n"] == n]
        ps = np.array(sorted({r["target_pressure"] for r in mine}))
        means = {key: np.array([np.mean([r[key] for r in mine if r["target_pressure"] == p])
                                for p in ps]) for key in ("dZ", "G_over_B")}
        dz = means["dZ"]
        line, = axes[0].loglog(ps[dz > 0], dz[dz > 0], "o-", ms=3, label=f"N = {n}")
        half = 1.0 / np.mean([r["n_backbone"] for r in mine])   # half a contact: 2 * 0.5 / N'
        axes[0].loglog(ps[dz == 0], np.full((dz == 0).sum(), half), "o", mfc="none", ms=4,
                       color=line.get_color())
        gb = means["G_over_B"]
        axes[1].loglog(ps[gb > 0], gb[gb > 0], "o-", ms=3, color=line.get_color(),
                       label=f"N = {n}")
        for ax, key in zip(axes[:2], ("dZ", "G_over_B")):
            f = fits[n][key]
            if f:
                grid = np.array([ps[ps * n * n >= f["threshold"]].min(), ps.max()])
                ax.loglog(grid, f["prefactor"] * grid ** f["exponent"], "--",
                          color=line.get_color(), lw=1)
        x = np.array([r["target_pressure"] * n ** 2 for r in mine])
        excess = np.array([r["excess_contacts"] for r in mine], float)
        axes[2].loglog(x[excess > 0], 2.0 * excess[excess > 0], "o", ms=3,
                       color=line.get_color(), label=f"N = {n}")
        axes[2].loglog(x[excess == 0], np.ones((excess == 0).sum()), "o", mfc="none", ms=3,
                       color=line.get_color())
        g = np.array([r["G_over_B"] for r in mine])
        axes[3].loglog(x[g > 0], g[g > 0] * n, "o", ms=3, color=line.get_color(),
                       label=f"N = {n}")
    labels = ("Z - Z_iso (mean; open: no excess contact)", "G / B (mean; gaps: mean G < 0)",
              "(Z - Z_iso) N' (open: none, drawn at 1)", "(G / B) N (G > 0 only)")
    for ax, label, x in zip(axes, labels, ("p", "p", "p N^2", "p N^2")):
        ax.set_ylabel(label, fontsize=8)
        ax.set_xlabel(x)
        ax.legend(fontsize=7)
    fig.suptitle("Fixed-shape packings down to p = 1e-12 (double-double below the double "
                 "floor); dashed: p^c fitted over p N^2 >= the threshold", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, stamp=run_stamp())
    plt.close(fig)


def main():
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=positive_int, nargs="+", default=[64, 256],
                        help="system sizes")
    parser.add_argument("--packings", type=positive_int, default=4, help="packings per size")
    parser.add_argument("--p-max", type=positive_float, default=1e-2,
                        help="highest pressure, jammed first")
    parser.add_argument("--p-min", type=positive_float, default=1e-12,
                        help="lowest pressure")
    parser.add_argument("--per-decade", type=positive_int, default=2,
                        help="pressures per decade")
    parser.add_argument("--collapse", type=positive_float, default=10.0,
                        help="the square-root fits use p N^2 at least this")
    parser.add_argument("--quick", action="store_true",
                        help="N = 32, 2 packings, down to 1e-10 (overrides the above)")
    parser.add_argument("--out", type=Path, default=Path("out/deep_jamming"),
                        help="output folder")
    parser.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    args = parser.parse_args()
    if args.quick:
        args.n, args.packings, args.p_min = [32], 2, 1e-10
    if not args.p_min < args.p_max:
        parser.error(f"argument --p-min: must be below --p-max ({args.p_max:g}), "
                     f"got {args.p_min:g}")
    args.out.mkdir(parents=True, exist_ok=True)
    pressures = ladder(args.p_max, args.p_min, args.per_decade)
    rows, fits, summary = [], {}, []
    with RecordWriter(args.out / "rows.csv") as records:
        for n in args.n:
            start = time.perf_counter()
            with ProgressBar(args.packings, f"N={n}", enabled=not args.no_progress) as bar:
                for seed in range(args.packings):
                    atoms = random_packing(n, 0.84, seed=seed)
                    atoms.calc = GranularCalculator()
                    for p, precision, result in decompress(atoms, pressures):
                        row = dict(n=n, packing=seed, **measure(atoms, p, precision, result))
                        records.write(row)
                        rows.append(row)
                    bar.update(1)
            mine = [r for r in rows if r["n"] == n]
            fits[n] = {}
            for key in ("dZ", "G_over_B"):
                f = fit(mine, key, n, args.collapse)
                fits[n][key] = None if f is None else dict(f, threshold=args.collapse)
            lowest = [r for r in mine if r["target_pressure"] == pressures[-1]]
            summary.append({
                "n": n, "packings": args.packings, "seconds": time.perf_counter() - start,
                "fits": fits[n],
                "at_p_min": {
                    "pressure": float(pressures[-1]),
                    "excess_contacts": [r["excess_contacts"] for r in lowest],
                    "worst_force_balance": max(r["force_balance"] for r in lowest),
                    "backbone_stable": sum(r["backbone_stable"] for r in lowest),
                    "verdicts": [r["verdict"] for r in lowest]}})
    plot(rows, args.n, fits, args.out / "deep_jamming.png")
    text = report(summary, args.collapse)
    (args.out / "summary.json").write_text(json.dumps({"sizes": summary, "markdown": text,
                                                       "collapse": args.collapse}, indent=2))
    print(text)


def report(summary, collapse):
    """The table in markdown."""
    lines = [f"| N | packings | Z - Z_iso exponent (p N^2 >= {collapse:g}) | G/B exponent | "
             "excess contacts at p_min | worst max|F|/(p d) at p_min | backbone stable | s |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summary:
        def exponent(key):
            f = s["fits"][key]
            return "n/a" if f is None else f"{f['exponent']:.3f} ({f['points']} points)"
        low = s["at_p_min"]
        lines.append(f"| {s['n']} | {s['packings']} | {exponent('dZ')} | "
                     f"{exponent('G_over_B')} | {low['excess_contacts']} | "
                     f"{low['worst_force_balance']:.1e} | {low['backbone_stable']} of "
                     f"{s['packings']} | {s['seconds']:.0f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(run_command(main))

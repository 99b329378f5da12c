"""Time to a certified packing, and its force balance, against the pressure: double and
double-double.

    python -m benchmarks deep                                 # N = 256, 1024
    python -m benchmarks deep --sizes 4096 --pressures 1e-12
    python -m benchmarks deep --smoke                         # N = 32: that every path runs

For each N, one random state (``random_packing(N, 0.84, seed)``) per target
pressure, jammed from it at fixed shape twice:

- double: ``jam(atoms, p)`` (default ``ftol = 1e-4``); below its floor
  (``smallest_resolvable_pressure``) it refuses, reported as such;
- double-double: ``jam(atoms, p, precision="double-double", ftol=1e-10)``;

then ``certify(atoms, p)``.  Reported: the wall time of the jam and the
certificate together, the achieved ``max |F| / (p dbar)``, whether the
backbone is positive definite, the verdict and the excess contacts over the
fixed-shape isostatic count.  One packing per cell: times vary by tens of
per cent between seeds and with the machine's load.
"""
import time

import numpy as np

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import mean_diameter
from ase_granular.certificate import certify
from ase_granular.jamming import smallest_resolvable_pressure
from ase_granular.optimize.refine import largest_force

from .study import Study

PRESSURES = "1e-6,1e-8,1e-10,1e-12"


def one(n, p, precision, seed):
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator()
    floor = smallest_resolvable_pressure(atoms)
    if precision == "double" and p < floor:
        return {"n": n, "p": p, "precision": precision, "refused": True, "floor": floor}
    start = time.perf_counter()
    if precision == "double":
        jam(atoms, p)
    else:
        jam(atoms, p, precision="double-double", ftol=1e-10)
    certificate = certify(atoms, p)
    seconds = time.perf_counter() - start
    backbone = certificate.backbone
    return {"n": n, "p": p, "precision": precision, "refused": False, "floor": floor,
            "seconds": seconds,
            "force_balance": largest_force(atoms.get_forces()) / (p * mean_diameter(atoms)),
            "backbone_stable": bool(backbone is not None and not backbone.negative
                                    and not backbone.zero),
            "verdict": certificate.verdict,
            "excess": int(certificate.excess_contacts["fixed"])}


class Deep(Study):

    @classmethod
    def arguments(cls, p):
        p.add_argument("--sizes", default="256,1024")
        p.add_argument("--pressures", default=PRESSURES)
        p.add_argument("--seed", type=int, default=1)

    @classmethod
    def smoke(cls, o):
        o.sizes, o.pressures = "32", "1e-6,1e-10"

    def setup(self):
        """Every compiled path once, untimed (a fresh checkout compiles for half a minute)."""
        for p in (1e-6, 1e-10):
            for precision in ("double", "double-double"):
                one(32, p, precision, 0)

    def run(self):
        o = self.options
        rows = []
        for n in (int(s) for s in o.sizes.split(",")):
            for p in (float(s) for s in o.pressures.split(",")):
                for precision in ("double", "double-double"):
                    rows.append(one(n, p, precision, o.seed))
                    print(rows[-1], flush=True)
        return {"rows": rows}

    def report(self, results):
        figure(results["rows"], self.options.json.parent / "deep.png")
        lines = ["Time to a certified packing (jam and certify, fixed shape) and the force "
                 "balance reached:", "",
                 "| N | p | precision | s | max|F| / (p d) | backbone stable | verdict | "
                 "excess contacts |", "|---:|---:|---|---:|---:|---|---|---:|"]
        for r in results["rows"]:
            if r["refused"]:
                lines.append(f"| {r['n']} | {r['p']:g} | {r['precision']} | refused (floor "
                             f"{r['floor']:.1e}) | | | | |")
                continue
            lines.append(f"| {r['n']} | {r['p']:g} | {r['precision']} | {r['seconds']:.1f} | "
                         f"{r['force_balance']:.1e} | {r['backbone_stable']} | "
                         f"{r['verdict']} | {r['excess']} |")
        return "\n".join(lines)


def figure(rows, path):
    """Time to a certified packing against the force balance reached, one point a cell."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    markers = {"double": "o", "double-double": "s"}
    sizes = sorted({r["n"] for r in rows})
    colours = dict(zip(sizes, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for r in rows:
        if r["refused"]:
            continue
        ax.loglog(r["force_balance"], r["seconds"], markers[r["precision"]],
                  color=colours[r["n"]], mfc="none" if r["precision"] == "double" else None)
        ax.annotate(f"{r['p']:g}", (r["force_balance"], r["seconds"]), fontsize=6,
                    xytext=(3, 3), textcoords="offset points")
    for n in sizes:
        ax.plot([], [], "s", color=colours[n], label=f"N = {n}")
    ax.plot([], [], "o", mfc="none", color="grey", label="double (refused below its floor)")
    ax.plot([], [], "s", color="grey", label="double-double")
    ax.set_xlabel("max |F| / (p d) reached")
    ax.set_ylabel("s to a certified packing (jam + certify)")
    ax.set_title("Time against error, fixed shape; labels: the target p", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


STUDY = Deep

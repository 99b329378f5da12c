"""Time to a certified packing, and its force balance, against the pressure: double and
double-double.

    python -m benchmarks deep                                 # N = 256, 1024
    python -m benchmarks deep --sizes 4096 --pressures 1e-12
    python -m benchmarks deep --cells free --pressures 1e-6,1e-12
    python -m benchmarks deep --smoke                         # N = 32: that every path runs

For each N, cell mode and target pressure, one random state
(``random_packing(N, 0.84, seed)``), jammed from it twice:

- double: ``jam(atoms, p, cell=cell)`` (default ``ftol = 1e-4``); below its
  floor (``smallest_resolvable_pressure``) it refuses, reported as such; with
  the cell free it is not run below the double-double protocol's start
  (``START_FACTOR`` times the floor), where FIRE at fixed pressure ran past a
  million steps;
- double-double: ``jam(atoms, p, precision="double-double", ftol=1e-10,
  cell=cell)``;

then ``certify(atoms, p)``.  Reported: the wall time of the jam and the
certificate together, the achieved ``max |F| / (p dbar)`` and, with the cell
free, ``max |s + p I| / p``, whether the backbone is positive definite, the
verdict and the excess contacts over the isostatic count of the cell mode.
One packing per cell: times vary by tens of per cent between seeds and with
the machine's load.
"""
import time

import numpy as np

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import mean_diameter
from ase_granular.cell import thickness
from ase_granular.certificate import certify
from ase_granular.deep import START_FACTOR
from ase_granular.jamming import smallest_resolvable_pressure
from ase_granular.optimize.refine import largest_force

from .study import Study

PRESSURES = "1e-6,1e-8,1e-10,1e-12"


def one(n, p, precision, seed, cell="fixed"):
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator()
    floor = smallest_resolvable_pressure(atoms)
    lowest = floor * (START_FACTOR if cell == "free" else 1.0)
    if precision == "double" and p < lowest:
        return {"n": n, "p": p, "precision": precision, "cell": cell, "refused": True,
                "floor": floor, "lowest": lowest}
    start = time.perf_counter()
    if precision == "double":
        jam(atoms, p, cell=cell)
    else:
        jam(atoms, p, precision="double-double", ftol=1e-10, cell=cell)
    certificate = certify(atoms, p)
    seconds = time.perf_counter() - start
    backbone = certificate.backbone
    stress = atoms.get_stress(voigt=True)[[0, 1, 5]] * thickness(atoms.cell.array)
    return {"n": n, "p": p, "precision": precision, "cell": cell, "refused": False,
            "floor": floor, "seconds": seconds,
            "force_balance": largest_force(atoms.get_forces()) / (p * mean_diameter(atoms)),
            "stress_residual": float(np.abs(stress + np.array([p, p, 0.0])).max() / p),
            "backbone_stable": bool(backbone is not None and not backbone.negative
                                    and not backbone.zero),
            "verdict": certificate.verdict,
            "excess": int(certificate.excess_contacts[cell])}


class Deep(Study):

    @classmethod
    def arguments(cls, p):
        p.add_argument("--sizes", default="256,1024")
        p.add_argument("--pressures", default=PRESSURES)
        p.add_argument("--seed", type=int, default=1)
        p.add_argument("--cells", default="fixed", help="cell modes, comma-separated "
                       "(fixed, free; default: fixed)")

    @classmethod
    def smoke(cls, o):
        o.sizes, o.pressures, o.cells = "32", "1e-6,1e-10", "fixed,free"

    def setup(self):
        """Every compiled path once, untimed (a fresh checkout compiles for half a minute)."""
        for cell in self.options.cells.split(","):
            for p in (1e-6, 1e-10):
                for precision in ("double", "double-double"):
                    one(32, p, precision, 0, cell)

    def run(self):
        o = self.options
        rows = []
        for cell in o.cells.split(","):
            for n in (int(s) for s in o.sizes.split(",")):
                for p in (float(s) for s in o.pressures.split(",")):
                    for precision in ("double", "double-double"):
                        rows.append(one(n, p, precision, o.seed, cell))
                        print(rows[-1], flush=True)
        return {"rows": rows}

    def report(self, results):
        figure(results["rows"], self.options.json.parent / "deep.png")
        lines = ["Time to a certified packing (jam and certify) and the force balance "
                 "reached; the stress residual with the cell free:", "",
                 "| cell | N | p | precision | s | max|F| / (p d) | max|s + p I| / p | "
                 "backbone stable | verdict | excess contacts |",
                 "|---|---:|---:|---|---:|---:|---:|---|---|---:|"]
        for r in results["rows"]:
            cell = r.get("cell", "fixed")
            head = f"| {cell} | {r['n']} | {r['p']:g} | {r['precision']} |"
            if r["refused"]:
                why = (f"refused (floor {r['floor']:.1e})" if r["p"] < r["floor"] else
                       f"not run (below {r['lowest']:.1e})")
                lines.append(f"{head} {why} | | | | | |")
                continue
            residual = f"{r['stress_residual']:.1e}" if cell == "free" else ""
            lines.append(f"{head} {r['seconds']:.1f} | {r['force_balance']:.1e} | {residual} | "
                         f"{r['backbone_stable']} | {r['verdict']} | {r['excess']} |")
        return "\n".join(lines)


def figure(rows, path):
    """Time to a certified packing against the force balance reached, one point a cell."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    markers = {("double", "fixed"): "o", ("double-double", "fixed"): "s",
               ("double", "free"): "^", ("double-double", "free"): "D"}
    sizes = sorted({r["n"] for r in rows})
    colours = dict(zip(sizes, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for r in rows:
        if r["refused"]:
            continue
        ax.loglog(r["force_balance"], r["seconds"],
                  markers[(r["precision"], r.get("cell", "fixed"))],
                  color=colours[r["n"]], mfc="none" if r["precision"] == "double" else None)
        ax.annotate(f"{r['p']:g}", (r["force_balance"], r["seconds"]), fontsize=6,
                    xytext=(3, 3), textcoords="offset points")
    for n in sizes:
        ax.plot([], [], "s", color=colours[n], label=f"N = {n}")
    ax.plot([], [], "o", mfc="none", color="grey", label="double (refused below its floor)")
    ax.plot([], [], "s", color="grey", label="double-double")
    if any(r.get("cell") == "free" for r in rows):
        ax.plot([], [], "^", mfc="none", color="grey", label="double, cell free")
        ax.plot([], [], "D", color="grey", label="double-double, cell free")
    ax.set_xlabel("max |F| / (p d) reached")
    ax.set_ylabel("s to a certified packing (jam + certify)")
    ax.set_title("Time against error; labels: the target p", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


STUDY = Deep

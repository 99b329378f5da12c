"""The cost of one double-double energy+forces+stress call against the double one.

    python -m benchmarks extended                 # N = 1024, 4096
    python -m benchmarks extended --smoke         # N = 64: that every path runs

A jammed-like random packing of N discs (``random_packing``, phi = 0.9, tilt
0.1, FIRE to max |F| < 1e-8), low parts of half an ulp at random.  Two
pairs of timings, interleaved, each the minimum of ``REPEATS`` calls:

- kernel: ``kernels.energy_forces_stress_spread`` on the pair view without
  overlaps, against ``extended.overlaps_spread`` (the double-double pair
  vectors and overlaps) followed by the same kernel on the view that carries
  them;
- entry point: the calculator's energy, forces and stress after a change of
  the positions (``calc.calculate``, the list reused), on the Atoms without
  low parts and on a copy with them (the completeness margin asked, the
  overlaps formed, the kernel run).

Whether the plain path slowed is the before/after question of
``python -m benchmarks.compare`` (two source trees, interleaved).
"""
import time

import numpy as np

from ase_granular import GranularCalculator, kernels, random_packing
from ase_granular import extended
from ase_granular.cell import planar_cell
from ase_granular.optimize import FIRE

from .study import Study

REPEATS = 200


def best(call, repeats=REPEATS):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        call()
        times.append(time.perf_counter() - t)
    return min(times)


def measure(n, repeats, rounds):
    atoms = random_packing(n, phi=0.9, tilt=0.1, seed=1)
    atoms.calc = GranularCalculator()
    FIRE(atoms, logfile=None).run(fmax=1e-8)
    rng = np.random.default_rng(0)
    lo = np.zeros((n, 3))
    lo[:, :2] = rng.uniform(-0.5, 0.5, (n, 2)) * np.spacing(np.abs(atoms.positions[:, :2]))
    atoms.arrays["positions_lo"] = lo
    dd = atoms.copy()
    dd.calc = GranularCalculator()
    del atoms.arrays["positions_lo"]
    view = atoms.calc.pair_view(atoms)
    H, volume = planar_cell(atoms.cell.array, atoms.pbc)
    pos = atoms.arrays["positions"]

    def plain_kernel():
        kernels.energy_forces_stress_spread(volume, *view)

    def dd_kernel():
        overlap_p, vector_pc, _, _ = extended.overlaps_spread(pos, lo, H, np.zeros((2, 2)),
                                                              *view)
        kernels.energy_forces_stress_spread(
            volume, *view._replace(overlap_p=overlap_p, vector_pc=vector_pc))

    step = np.zeros_like(pos)
    step[0, 0] = 1e-12

    def plain_api():
        atoms.positions += step          # a change: the list is reused, the kernel runs
        atoms.calc.calculate(atoms, ["energy", "forces", "stress"])

    def dd_api():
        dd.positions += step
        dd.calc.calculate(dd, ["energy", "forces", "stress"])

    for call in (plain_kernel, dd_kernel, plain_api, dd_api):
        call()                                    # compiled, list built
    times = {"kernel": [[], []], "entry point": [[], []]}
    for _ in range(rounds):                       # interleaved rounds
        times["kernel"][0].append(best(plain_kernel, repeats))
        times["kernel"][1].append(best(dd_kernel, repeats))
        times["entry point"][0].append(best(plain_api, repeats))
        times["entry point"][1].append(best(dd_api, repeats))
    return {"n": n, "pairs": int(atoms.calc.neighbour_list.n_pairs), "times": times}


class Extended(Study):

    @classmethod
    def arguments(cls, p):
        p.add_argument("--sizes", default="1024,4096")
        p.add_argument("--repeats", type=int, default=REPEATS, help="calls per timing")
        p.add_argument("--rounds", type=int, default=5, help="interleaved rounds")

    @classmethod
    def smoke(cls, o):
        o.sizes, o.repeats, o.rounds = "64", 3, 1

    def run(self):
        o = self.options
        return {"rows": [measure(int(n), o.repeats, o.rounds) for n in o.sizes.split(",")]}

    def report(self, results):
        lines = ["Energy, forces and stress: double against double-double (microseconds, the "
                 "minimum over calls and rounds):", "",
                 "| N | list entries | kernel, double | kernel, double-double | ratio | "
                 "entry point, double | entry point, double-double | ratio |",
                 "|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in results["rows"]:
            (ka, kb), (ea, eb) = ((min(a) * 1e6, min(b) * 1e6) for a, b in
                                  (r["times"]["kernel"], r["times"]["entry point"]))
            lines.append(f"| {r['n']} | {r['pairs']} | {ka:.1f} | {kb:.1f} | {kb / ka:.2f} | "
                         f"{ea:.1f} | {eb:.1f} | {eb / ea:.2f} |")
        return "\n".join(lines)


STUDY = Extended

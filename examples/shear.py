"""Jam a packing of soft discs, shear it quasistatically, write records and pictures.

    python examples/shear.py                      # 256 discs, p = 1e-3, strain 0.2
    python examples/shear.py --n 1024 --max-strain 1.5 --step 5e-4 --out out/big

Writes to the output folder: ``jammed.extxyz`` (the packing before shear),
``records.csv`` (one line per strain step, written as it goes),
``sheared.extxyz``, ``packing.png`` (discs and force chains at the final
strain) and ``stress_strain.png``.
"""
import sys
import time
from pathlib import Path

from ase_granular import GranularCalculator, random_packing
from ase_granular.cli import (ArgumentParser, non_negative_float, non_negative_int,
                              positive_float, positive_int, run_command)
from ase_granular.io import read_records, write_packing
from ase_granular.jamming import jam
from ase_granular.plotting import model_stress_unit, plot_packing, plot_stress_strain, run_stamp
from ase_granular.shear import quasistatic_shear


def main():
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=positive_int, default=256, help="number of discs")
    parser.add_argument("--pressure", type=positive_float, default=1e-3,
                        help="2D pressure of the packing")
    parser.add_argument("--alpha", type=positive_float, default=2.0,
                        help="overlap exponent (2.5: Hertz)")
    parser.add_argument("--max-strain", type=non_negative_float, default=0.2,
                        help="final shear strain")
    parser.add_argument("--step", type=positive_float, default=1e-3, help="strain increment")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="seed of the random packing")
    parser.add_argument("--out", type=Path, default=Path("out/shear"), help="output folder")
    parser.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    start = time.perf_counter()
    atoms = random_packing(args.n, 0.86, seed=args.seed)
    atoms.calc = GranularCalculator(alpha=args.alpha)
    jammed = jam(atoms, args.pressure)
    write_packing(args.out / "jammed.extxyz", atoms)
    print(f"jammed {args.n} discs: phi = {jammed['phi']:.5f}, p = {jammed['pressure']:.4g}, "
          f"Z = {jammed['Z_stable']:.3f} without {jammed['n_rattlers']} rattlers "
          f"({time.perf_counter() - start:.1f} s)")

    try:
        records = quasistatic_shear(atoms, args.max_strain, args.step,
                                    records=args.out / "records.csv", progress=not args.no_progress)
    except KeyboardInterrupt:   # each record is a whole line, flushed as it is computed
        done = len(read_records(args.out / "records.csv"))
        raise KeyboardInterrupt(f"{done} strain steps recorded in {args.out / 'records.csv'}") \
            from None
    write_packing(args.out / "sheared.extxyz", atoms)
    changes = sum(r["contacts_made"] + r["contacts_broken"] for r in records)
    print(f"sheared to strain {records[-1]['strain']:g} in {len(records) - 1} steps: "
          f"tau = {records[-1]['shear_stress']:.4g}, p = {records[-1]['pressure']:.4g}, "
          f"{changes} contact changes")

    unit, label = model_stress_unit(atoms)
    plot_packing(atoms, args.out / "packing.png",
                 title=f"N = {args.n}, strain {records[-1]['strain']:g}, "
                       f"p = {records[-1]['pressure'] / unit:.2g} {label}", stamp=run_stamp())
    plot_stress_strain(read_records(args.out / "records.csv"), args.out / "stress_strain.png",
                       packing=atoms, stamp=run_stamp(),
                       title=f"AQS, N = {args.n}, p0 = {args.pressure:g}, alpha = {args.alpha:g}")
    print(f"wrote {args.out}/ in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    sys.exit(run_command(main))

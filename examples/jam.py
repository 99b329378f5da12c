"""Jammed packings at several pressures (one packing, jammed at the lowest, then compressed).

    python examples/jam.py
    python examples/jam.py --n 1024 --alpha 2.5 --pressures 1e-2 1e-4 1e-6

Prints phi, Z (all discs and without rattlers), p and the energy per disc,
and writes each packing as ``out/jam/p<pressure>.extxyz``.
"""
import sys
import time
from pathlib import Path

from ase_granular import GranularCalculator, random_packing
from ase_granular.cli import (ArgumentParser, non_negative_int, positive_float, positive_int,
                              run_command)
from ase_granular.io import write_packing
from ase_granular.jamming import jam, set_packing_fraction, smallest_resolvable_pressure


def main():
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=positive_int, default=256, help="number of discs")
    parser.add_argument("--alpha", type=positive_float, default=2.0,
                        help="overlap exponent (2.5: Hertz)")
    parser.add_argument("--pressures", type=positive_float, nargs="+", help="target 2D pressures",
                        default=[1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7])
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="seed of the random packing")
    parser.add_argument("--out", type=Path, default=Path("out/jam"), help="output folder")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    atoms = random_packing(args.n, 0.8, seed=args.seed)
    atoms.calc = GranularCalculator(alpha=args.alpha)
    # every target checked before any work: at about phi_J (0.84), where jam compresses to
    near_jamming = atoms.copy()
    near_jamming.calc = GranularCalculator(alpha=args.alpha)
    set_packing_fraction(near_jamming, 0.84)
    lowest = smallest_resolvable_pressure(near_jamming)
    too_low = [p for p in args.pressures if p < lowest]
    if too_low:
        raise ValueError(f"--pressures {' '.join(f'{p:g}' for p in too_low)}: below "
                         f"{lowest:.2g}, where double precision cannot resolve the overlaps "
                         f"of {args.n} discs at alpha = {args.alpha:g}; raise them or alpha")
    print(f"{'p target':>9} {'phi':>9} {'Z':>6} {'Z_stable':>8} {'rattlers':>8} "
          f"{'p':>10} {'E/N':>10} {'max|F|':>9} {'time':>6}")
    for target in sorted(args.pressures):  # as pressure_series: up from the jamming point
        start = time.perf_counter()
        r = jam(atoms, target)
        atoms.info["target_pressure"] = target
        write_packing(args.out / f"p{target:.0e}.extxyz", atoms)
        print(f"{target:9.1e} {r['phi']:9.6f} {r['Z']:6.3f} {r['Z_stable']:8.3f} "
              f"{r['n_rattlers']:8d} {r['pressure']:10.4e} {r['energy_per_disc']:10.3e} "
              f"{r['fmax']:9.2e} {time.perf_counter() - start:5.1f}s")


if __name__ == "__main__":
    sys.exit(run_command(main))

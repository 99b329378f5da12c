"""The distribution of the jamming packing fraction phi_J against N, from a Dask sweep.

    python examples/phi_j_distribution.py                      # N = 64, 128, 256, 20 seeds
    python examples/phi_j_distribution.py --seeds 100 --workers 2
    python examples/phi_j_distribution.py --scheduler tcp://host:8786

Each task jams one random packing at a low pressure (phi - phi_J ~ p / k there,
far below the spread of phi_J), so phi at that pressure estimates phi_J.  The
sweep is stored in ``out/phi_j/sweep`` and resumes if interrupted.  Plots the
distributions and their width against N, which O'Hern et al. (PRE 68, 011306,
2003) find to shrink as N^-Omega with Omega about 0.55 in 2D.
"""
import argparse
from pathlib import Path

import numpy as np

from ase_granular.ensemble import Sweep, run_sweep


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--pressure", type=float, default=1e-5)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--scheduler", default=None)
    parser.add_argument("--out", type=Path, default=Path("out/phi_j"))
    args = parser.parse_args()

    sweep = Sweep("jam", {"n": args.sizes, "seed": list(range(args.seeds))},
                  {"pressure": args.pressure})
    client = None
    if args.scheduler:
        from dask.distributed import Client
        client = Client(args.scheduler)
    records = run_sweep(sweep, args.out / "sweep", client=client, workers=args.workers)
    phi = {n: np.array([r["figures"]["phi"] for r in records
                        if r["status"] == "ok" and r["params"]["n"] == n]) for n in args.sizes}
    print(f"{'N':>6} {'packings':>8} {'phi_J mean':>11} {'width (std)':>12}")
    for n in args.sizes:
        print(f"{n:6d} {len(phi[n]):8d} {phi[n].mean():11.5f} {phi[n].std(ddof=1):12.5f}")
    sizes = np.array(args.sizes, dtype=float)
    widths = np.array([phi[n].std(ddof=1) for n in args.sizes])
    omega = -np.polyfit(np.log(sizes), np.log(widths), 1)[0]
    print(f"width ~ N^-Omega with Omega = {omega:.2f} (O'Hern et al. 2003: about 0.55)")
    plot(phi, sizes, widths, omega, args.out / "phi_j_distribution.png")


def plot(phi, sizes, widths, omega, path):
    import matplotlib
    import matplotlib.ticker
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    for n, values in phi.items():
        left.hist(values, bins=12, histtype="step", density=True, label=f"N = {n}")
    left.set(xlabel=r"$\phi_J$", ylabel="density", title=r"distribution of $\phi_J$")
    left.legend()
    right.loglog(sizes, widths, "o")
    right.loglog(sizes, widths[0] * (sizes / sizes[0]) ** -omega, "-",
                 label=rf"$N^{{-{omega:.2f}}}$")
    right.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    right.set_xticks(sizes, [str(int(n)) for n in sizes])
    right.set(xlabel="N", ylabel=r"width of $P(\phi_J)$", title="width against N")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

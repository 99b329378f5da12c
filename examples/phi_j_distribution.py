"""The distribution of the jamming packing fraction phi_J against N, from a Dask sweep.

    python examples/phi_j_distribution.py                      # N = 64, 128, 256, 20 seeds
    python examples/phi_j_distribution.py --seeds 100 --workers 2
    python examples/phi_j_distribution.py --scheduler tcp://host:8786
    python examples/phi_j_distribution.py --serial --sizes 16 32 --seeds 3   # no Dask, small

Each task jams one random packing at a low pressure (phi - phi_J ~ p / k there,
far below the spread of phi_J), so phi at that pressure estimates phi_J.  The
sweep is stored in ``out/phi_j/sweep`` and resumes if interrupted.  Plots the
distributions and their width against N, which O'Hern et al. (PRE 68, 011306,
2003) find to shrink as N^-Omega with Omega about 0.55 in 2D.

Omega is the slope of a straight-line fit of log(width) against log(N), each
point weighted by its sample size: the standard deviation of n samples of a
normal distribution has a relative standard error of about 1/sqrt(2(n - 1)),
which gives the printed standard error of Omega.  A run whose standard error
exceeds ``OMEGA_RESOLUTION`` is too small to tell Omega = 0.55 from its
neighbours and says so, with the seeds that would be enough (the default
20 seeds give about +-0.17; 100 seeds at N = 32 ... 256 about +-0.05).
Writes ``phi_j_distribution.png`` and ``summary.json`` to ``--out``.
"""
import json
import sys
from pathlib import Path

import numpy as np

from ase_granular.cli import (ArgumentParser, positive_float, positive_int, require_dask,
                              run_command)
from ase_granular.sweep import Sweep, run_sweep

#: the largest standard error of Omega for which the exponent is worth printing
#: without a warning: 2 standard errors then separate 0.55 from 0.45 and 0.65
OMEGA_RESOLUTION = 0.05


def main():
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=positive_int, nargs="+", default=[64, 128, 256],
                        help="numbers of discs")
    parser.add_argument("--seeds", type=positive_int, default=20, help="packings per size")
    parser.add_argument("--pressure", type=positive_float, default=1e-5,
                        help="the low pressure whose phi estimates phi_J")
    parser.add_argument("--workers", type=positive_int, default=None,
                        help="local Dask worker processes (default: one per core)")
    parser.add_argument("--scheduler", default=None, help="address of a running Dask scheduler")
    parser.add_argument("--serial", action="store_true",
                        help="run the sweep in this process, without Dask")
    parser.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    parser.add_argument("--out", type=Path, default=Path("out/phi_j"), help="output folder")
    args = parser.parse_args()
    # what the analysis needs, checked before any packing is made
    if len(set(args.sizes)) < 2 or args.seeds < 3:
        raise ValueError(f"the width against N needs at least 2 sizes and 3 seeds; got sizes "
                         f"{sorted(set(args.sizes))} and --seeds {args.seeds}")
    if args.serial and args.scheduler:
        raise ValueError("--serial runs without Dask: leave out --scheduler")
    if not args.serial:
        require_dask()

    sweep = Sweep("jam", {"n": sorted(set(args.sizes)), "seed": list(range(args.seeds))},
                  {"pressure": args.pressure})
    client = "serial" if args.serial else None
    if args.scheduler:
        from dask.distributed import Client
        try:
            client = Client(args.scheduler, timeout="10s")
        except OSError as error:   # unreachable, or no scheduler there
            raise ValueError(f"no Dask scheduler reached at {args.scheduler}: {error}") from None
    records = run_sweep(sweep, args.out / "sweep", client=client, workers=args.workers,
                        progress=not args.no_progress)
    phi = {n: np.array([r["figures"]["phi"] for r in records
                        if r["status"] == "ok" and r["params"]["n"] == n])
           for n in sorted(set(args.sizes))}
    report(phi, args.out)


def width_fit(phi):
    """Fit ``width = A N**-Omega`` to the standard deviations of ``phi[N]``.

    Weighted least squares on ``log(width)`` against ``log(N)``, the weight
    of a size ``2 (n - 1)`` for its n packings (the inverse variance of the
    log of a normal sample's standard deviation).  Returns a dict with
    ``sizes``, ``packings``, ``means``, ``widths``, ``omega``, ``omega_se``
    (its standard error) and ``log_prefactor``.
    """
    sizes = np.array(sorted(phi), dtype=float)
    counts = np.array([len(phi[n]) for n in sorted(phi)])
    if len(sizes) < 2 or np.any(counts < 3):
        got = dict(zip(sizes.astype(int).tolist(), counts.tolist()))
        raise ValueError(f"the width against N needs at least 2 sizes with 3 or more jammed "
                         f"packings each; got {got} (size: packings): run more seeds "
                         "(--seeds) or sizes (--sizes)")
    widths = np.array([phi[n].std(ddof=1) for n in sorted(phi)])
    x, y, w = np.log(sizes), np.log(widths), 2.0 * (counts - 1)
    x_mean = np.sum(w * x) / np.sum(w)
    spread = np.sum(w * (x - x_mean) ** 2)
    slope = np.sum(w * (x - x_mean) * (y - np.sum(w * y) / np.sum(w))) / spread
    return {"sizes": sizes.astype(int).tolist(), "packings": counts.tolist(),
            "means": [float(phi[n].mean()) for n in sorted(phi)], "widths": widths.tolist(),
            "omega": float(-slope), "omega_se": float(np.sqrt(1.0 / spread)),
            "log_prefactor": float(np.sum(w * (y - slope * x)) / np.sum(w))}


def report(phi, out):
    """Print the table and Omega, warn if the run is too small, write the figure and summary."""
    fit = width_fit(phi)
    print(f"{'N':>6} {'packings':>8} {'phi_J mean':>11} {'width (std)':>12}")
    for n, count, mean, width in zip(fit["sizes"], fit["packings"], fit["means"], fit["widths"]):
        print(f"{n:6d} {count:8d} {mean:11.5f} {width:12.5f}")
    omega, se = fit["omega"], fit["omega_se"]
    print(f"width ~ N^-Omega with Omega = {omega:.2f} +- {se:.2f} (standard error; "
          f"O'Hern et al. 2003: about 0.55)")
    if se > OMEGA_RESOLUTION:
        # the error falls as 1/sqrt(seeds): this many seeds per size would reach the resolution
        enough = int(np.ceil(min(fit["packings"]) * (se / OMEGA_RESOLUTION) ** 2))
        print(f"warning: {min(fit['packings'])} packings per size are too few for this "
              f"exponent: Omega = {omega:.2f} +- {se:.2f}; about {enough} seeds per size "
              f"(--seeds {enough}) bring the standard error to {OMEGA_RESOLUTION}",
              file=sys.stderr)
    (out / "summary.json").write_text(json.dumps(dict(fit, resolution=OMEGA_RESOLUTION),
                                                 indent=1))
    plot(phi, fit, out / "phi_j_distribution.png")


def plot(phi, fit, path):
    import matplotlib
    import matplotlib.ticker
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ase_granular.plotting import run_stamp, save_figure
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    for n, values in phi.items():
        left.hist(values, bins=12, histtype="step", density=True, label=f"N = {n}")
    left.set(xlabel=r"$\phi_J$", ylabel="density", title=r"distribution of $\phi_J$")
    left.legend()
    sizes, widths = np.array(fit["sizes"], dtype=float), np.array(fit["widths"])
    relative_se = 1.0 / np.sqrt(2.0 * (np.array(fit["packings"]) - 1))
    right.errorbar(sizes, widths, yerr=widths * relative_se, fmt="o", capsize=3,
                   label="std of $\\phi_J$ (± standard error)")
    line = np.geomspace(sizes.min(), sizes.max(), 50)
    right.loglog(line, np.exp(fit["log_prefactor"]) * line ** -fit["omega"], "-",
                 label=rf"fit: $N^{{-\Omega}}$, $\Omega = {fit['omega']:.2f} \pm "
                       rf"{fit['omega_se']:.2f}$")
    right.set_xscale("log")
    right.set_yscale("log")
    right.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    right.set_xticks(sizes, [str(int(n)) for n in sizes])
    right.set(xlabel="N", ylabel=r"width of $P(\phi_J)$", title="width against N")
    right.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=150, stamp=run_stamp())
    plt.close(fig)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(run_command(main))

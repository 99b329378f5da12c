"""PNG plots from the results dictionary: time vs N, time vs error, the skin study."""
import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SCALING = [  # (section, key, label, style)
    ("percall", "ase_EFS", "ours via ASE: get_forces()+get_stress()", "o-"),
    ("percall", "kernel_EFS", "ours, kernel energy_forces_stress", "o--"),
    ("percall", "numpy_EFS", "numpy+matscipy cached E+F+S", "s-"),
    ("percall", "trivial_EFS", "ASE's own overhead: a calculator that returns zeros", "x:"),
    ("percall", "build", "NeighbourList.rebuild", "^-"),
    ("percall", "matscipy_user", "matscipy neighbour_list('ijS')", "v--"),
    ("fire", "ours", "FIRE step, ase_granular.optimize", "D-"),
    ("fire", "ase", "FIRE step, ase.optimize", "D--"),
]
FLOOR = 1e-17   # where an error of exactly 0 is drawn on a log axis


def _series(results, section, key):
    ns, ts = [], []
    for n in results["sizes"]:
        entry = results.get(section, {}).get(str(n), {}).get(key)
        if entry:
            ns.append(n)
            ts.append(entry["median_s"])
    return np.array(ns), np.array(ts)


def time_vs_n(results, path):
    fig, (ax_t, ax_d) = plt.subplots(1, 2, figsize=(13, 5.2))
    for section, key, label, style in SCALING:
        ns, ts = _series(results, section, key)
        if len(ns):
            ax_t.loglog(ns, ts * 1e6, style, label=label)
            ax_d.semilogx(ns, ts / ns * 1e9, style, label=label)
    ax_t.set(xlabel="N (discs)", ylabel="time per call / step (us)",
             title="Median time per call (position change before each)")
    ax_d.set(xlabel="N (discs)", ylabel="time per disc (ns)", title="Per-disc cost")
    ax_d.set_yscale("log")
    for ax in (ax_t, ax_d):
        ax.grid(True, which="both", alpha=0.3)
    ax_t.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def time_vs_error(results, path):
    acc = results["accuracy"]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2), sharey=True)
    markers = {"rebuild": "o", "cached": "s", "naive_tol0.1": "^", "naive_tol0.2": "v",
               "kernel64": "D"}
    names = {"rebuild": "a fresh list at every call (skin 0)",
             "cached": "the package: cached list, exact reuse bound",
             "naive_tol0.1": "Verlet list, rebuilt after 0.1 d of motion",
             "naive_tol0.2": "Verlet list, rebuilt after 0.2 d of motion",
             "kernel64": "the package's kernel called directly (no ASE)"}
    for ax, phase in zip(axes, ("relax", "shear")):
        for key, s in acc[phase]["strategies"].items():
            err = s["vs_rebuild"]["force"] if s["vs_rebuild"] else s["vs_brute_force"]["force"]
            missing = s["vs_rebuild"]["snapshots_missing"] if s["vs_rebuild"] else 0
            ax.loglog(s["median_call_s"] * 1e6, max(err, FLOOR), markers.get(key, "o"),
                      markersize=10, label=f"{names.get(key, key)}: {s['builds']} builds, "
                                           f"{missing} snapshots missing contacts")
        ax.axhspan(FLOOR / 3, 1e-13, color="green", alpha=0.08, label="round-off")
        what = {"relax": "FIRE relaxation from random", "shear": "quasistatic shear"}[phase]
        ax.set(xlabel="median time per energy + forces + stress call (µs)",
               title=f"{what}: {acc[phase]['snapshots']} configurations, "
                     f"N = {acc['setup']['n']}")
        low, high = ax.get_xlim()
        ax.set_xticks([t for t in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000)
                       if low <= t <= high])
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_yticks([10.0 ** e for e in range(-18, 1, 3)])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7.5, loc="center right")
    axes[0].set_ylabel("largest force error over the trajectory (k d)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def skin_study(results, path):
    sk = results["skin"]
    fig, (ax_t, ax_b) = plt.subplots(1, 2, figsize=(13, 5.2))
    for rows, label, style in ((sk["relaxation"], "(a) FIRE relaxation", "o-"),
                               (sk["shear"], f"(b) {sk['strain_steps']}-step quasistatic shear",
                                "s-")):
        x = [r["skin_over_mean_diameter"] for r in rows]
        best = min(r["seconds"] for r in rows)
        ax_t.plot(x, [r["seconds"] / best for r in rows], style,
                  label=f"{label} (best {best:.3g} s)")
        ax_t.plot(x, [r["build_seconds"] / best for r in rows], style.replace("-", ":"),
                  label=f"{label}: part in list builds")
        ax_b.semilogy(x, [max(r["builds"], 0.5) for r in rows], style, label=label)
    ax_t.axvline(0.2, color="grey", ls="--", lw=1, label="package default 0.2")
    ax_t.set(xlabel="skin / mean diameter", ylabel="wall time / best time of the workload",
             title=f"Time against skin, N={sk['n']}")
    ax_b.set(xlabel="skin / mean diameter", ylabel="list builds (0 drawn at 0.5)",
             title="List builds against skin")
    for ax in (ax_t, ax_b):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_all(results, out_dir):
    """Every plot whose data is in ``results``; returns the paths written."""
    jobs = [("percall", "time_vs_n.png", time_vs_n),
            ("accuracy", "time_vs_error.png", time_vs_error),
            ("skin", "skin.png", skin_study)]
    written = []
    for needed, name, draw in jobs:
        if results.get(needed):
            path = out_dir / name
            draw(results, path)
            written.append(str(path))
    return written

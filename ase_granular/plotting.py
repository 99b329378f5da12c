"""Pictures (matplotlib, no pyplot state): packings with force chains, stress-strain curves.

Every function draws on a new :class:`matplotlib.figure.Figure` (or on a given
``ax``), saves it as PNG when ``path`` is given, and returns the figure.
"""
import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from .analysis import contact_network, disc_radii, rattlers
from .cell import box_flipped_cell, wrapped_positions

SMALL_COLOUR = "#9ecae1"
LARGE_COLOUR = "#fdae6b"
RATTLER_COLOUR = "#d9d9d9"
FORCE_COLOUR = "#a50f15"


def plot_packing(atoms, path=None, *, ax=None, forces=True, network=None,
                 max_linewidth=4.0, title=None, dpi=150):
    """Draw the discs in the (sheared) cell, periodic images at the edges, force chains.

    The cell is drawn box-flipped (tilt within +-1/2 of the first vector, the
    same lattice), so any strain shows a parallelogram close to the square.
    Small and large discs get two colours, rattlers grey.  With ``forces``,
    every contact is a line between the centres with width proportional to
    its normal force (``max_linewidth`` points for the largest).
    """
    if network is None:
        network = contact_network(atoms)
    if ax is None:
        fig = Figure(figsize=(6, 6))
        ax = fig.add_subplot()
    else:
        fig = ax.figure
    radii = disc_radii(atoms)
    Hf = box_flipped_cell(atoms.cell.array[:2, :2])
    centres = wrapped_positions(atoms.positions, Hf)
    images = np.array([n1 * Hf[0] + n2 * Hf[1] for n1 in (-1, 0, 1) for n2 in (-1, 0, 1)])

    corners = np.array([[0, 0], Hf[0], Hf[0] + Hf[1], Hf[1]])
    outline = Polygon(corners, closed=True, fill=False, edgecolor="k", linewidth=1.0, zorder=4)
    ax.add_patch(outline)
    clip = Polygon(corners, closed=True, transform=ax.transData)

    colours = np.where(radii > np.median(radii), LARGE_COLOUR, SMALL_COLOUR).astype(object)
    colours[rattlers(network)] = RATTLER_COLOUR
    discs = PatchCollection([Circle(c + t, r) for t in images for c, r in zip(centres, radii)],
                            facecolors=np.tile(colours, len(images)), edgecolors="0.3",
                            linewidths=0.4, zorder=1)
    discs.set_clip_path(clip)
    ax.add_collection(discs)

    if forces and len(network):
        start = centres[network.i]
        segments = [np.stack([start + t, start + t + network.branch], axis=1) for t in images]
        widths = np.tile(max_linewidth * network.force / network.force.max(), len(images))
        chains = LineCollection(np.concatenate(segments), linewidths=widths,
                                colors=FORCE_COLOUR, capstyle="round", zorder=3)
        chains.set_clip_path(clip)
        ax.add_collection(chains)

    margin = 0.02 * np.ptp(corners, axis=0).max()
    ax.set_xlim(corners[:, 0].min() - margin, corners[:, 0].max() + margin)
    ax.set_ylim(corners[:, 1].min() - margin, corners[:, 1].max() + margin)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    return _finish(fig, path, dpi)


def plot_stress_strain(records, path=None, *, title=None, dpi=150):
    """Shear stress, pressure and Z without rattlers against shear strain, three panels.

    ``records`` are the dicts of :func:`~ase_granular.shear.quasistatic_shear`
    (or read back with :func:`~ase_granular.io.read_records`).
    """
    strain = np.array([r["strain"] for r in records])
    fig = Figure(figsize=(6, 6.5))
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1, 1]})
    panels = [("shear_stress", r"shear stress $\tau$", "C0"),
              ("pressure", r"pressure $p$", "C1"),
              ("Z_stable", r"$Z$ (no rattlers)", "C2")]
    for ax, (key, label, colour) in zip(axes, panels):
        ax.plot(strain, [r[key] for r in records], "-", color=colour, lw=1.0)
        ax.set_ylabel(label)
    axes[0].axhline(0.0, color="0.6", lw=0.6)
    axes[-1].set_xlabel(r"shear strain $\gamma$")
    axes[0].set_title(title if title else "stresses in energy / area")
    fig.tight_layout()
    return _finish(fig, path, dpi)


def plot_jamming_scaling(rows, fits, fit_ranges, path=None, *, dpi=150):
    """Log-log scaling near jamming: p, E/N and Z - Z_iso against phi - phi_J.

    ``rows``: dicts with ``alpha``, ``dphi``, ``pressure``, ``energy_per_disc``,
    ``dZ``; ``fits[alpha][key] = (exponent, prefactor)`` and ``fit_ranges[key]
    = (p_lo, p_hi)`` (target pressures) as from :func:`~ase_granular.jamming.jamming_scaling`.
    Fitted points are filled, the others hollow; the fits are drawn over
    their range with the published exponents (``alpha - 1``, ``alpha``,
    ``1/2``) in the legend.
    """
    fig = Figure(figsize=(12, 4))
    axes = fig.subplots(1, 3)
    quantities = [("pressure", r"$p$", lambda a: a - 1),
                  ("energy_per_disc", r"$E/N$", lambda a: a),
                  ("dZ", r"$Z - Z_{\rm iso}$", lambda a: 0.5)]
    for n, alpha in enumerate(sorted(fits)):
        mine = [r for r in rows if r["alpha"] == alpha]
        dphi = np.array([r["dphi"] for r in mine])
        p = np.array([r["target_pressure"] for r in mine])
        colour = f"C{n}"
        for ax, (key, label, published) in zip(axes, quantities):
            y = np.array([r[key] for r in mine])
            lo, hi = fit_ranges[key][0] * (1 - 1e-9), fit_ranges[key][1] * (1 + 1e-9)
            shown = (dphi > 0) & (y > 0)
            fitted = shown & (p >= lo) & (p <= hi)
            ax.loglog(dphi[fitted], y[fitted], "o", ms=3, alpha=0.6, color=colour)
            ax.loglog(dphi[shown & ~fitted], y[shown & ~fitted], "o", ms=3, mfc="none",
                      alpha=0.6, color=colour)
            exponent, prefactor = fits[alpha][key]
            x = np.geomspace(dphi[fitted].min(), dphi[fitted].max(), 50)
            ax.loglog(x, prefactor * x ** exponent, "-", color=colour, lw=1.5,
                      label=rf"$\alpha={alpha:g}$: {exponent:.2f} (published {published(alpha):g})")
            ax.set_xlabel(r"$\phi - \phi_J$")
            ax.set_ylabel(label)
    for ax in axes:
        ax.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    return _finish(fig, path, dpi)


def _finish(fig, path, dpi):
    if path is not None:
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return fig

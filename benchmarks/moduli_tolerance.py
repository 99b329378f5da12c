"""How far from force balance ``elastic_constants`` can be and still give the shear modulus.

    python -m benchmarks moduli_tolerance             # N = 64, 128; p = 1e-6 .. 3e-2; 2 seeds
    python -m benchmarks moduli_tolerance --sizes 64 --pressures 1e-3 --seeds 1
    python -m benchmarks moduli_tolerance --smoke     # N = 32, one packing: that it runs

What the default ``force_tolerance`` of ``elastic_constants`` rests on
(``docs/performance.md``, "The force-balance tolerance of the moduli").  For
each size, pressure and seed: ``random_packing(N, 0.84, seed)`` with
``GranularCalculator()`` (harmonic), brought to the pressure by ``jam`` (its
default ``ftol``), where the residual ``ratio`` of ``force_balance`` (the
largest residual force on a backbone disc over the backbone's median contact
force, as ``elastic_constants`` checks it) is recorded; then relaxed by the
package FIRE to max|F_i| < 1e-12 times the median contact force, where the
reference ``G`` is computed.  The positions are then moved off that minimum
along ``--perturbations`` random directions (each a Gaussian vector per
disc), by amplitudes from 1e-6 to 1 times the median overlap
(rms per disc); at each: whether the contact set changed, the residual
ratio, and ``G`` (``check=False``) as the relative error
``|G - G_ref| / |G_ref|``.  Reported: per bin of the residual ratio, the
number of states (and how many changed their contacts), the median, 90th
percentile and largest relative error (states with no contact left apart);
the reference ``G`` of each packing, and the residual ratio that ``jam``
leaves.  Nothing here is timed.
"""
import numpy as np

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import contact_network, rattlers
from ase_granular.elasticity import elastic_constants, force_balance
from ase_granular.optimize import FIRE, fire_parameters

from .study import Study

BINS = (0.0, 1e-4, 1e-3, 1e-2, 0.03, 0.07, 0.3, 1.0, np.inf)
AMPLITUDES = np.logspace(-6, 0, 19)


def residual_ratio(atoms):
    network = contact_network(atoms)
    return force_balance(network, ~rattlers(network)).ratio, network


def contact_set(network):
    return set(zip(np.minimum(network.i, network.j).tolist(),
                   np.maximum(network.i, network.j).tolist()))


def packing(n, pressure, seed):
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator()
    jam(atoms, pressure)
    after_jam, network = residual_ratio(atoms)
    fmax = 1e-12 * float(np.median(network.force))
    FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=fmax, steps=10**7)
    return atoms, after_jam


def perturbed_errors(atoms, directions, rng):
    """(ratio, contacts changed, relative error of G) over the amplitudes and directions."""
    g_ref = elastic_constants(atoms).G
    reference = contact_network(atoms)
    scale, contacts = float(np.median(reference.overlap)), contact_set(reference)
    base = atoms.positions.copy()
    out = []
    for _ in range(directions):
        u = np.zeros_like(base)
        u[:, :2] = rng.standard_normal((len(atoms), 2))
        u /= np.sqrt(np.mean(np.sum(u ** 2, axis=1)))          # unit rms per disc
        for a in AMPLITUDES:
            atoms.positions = base + a * scale * u
            ratio, network = residual_ratio(atoms)
            changed = contact_set(network) != contacts
            try:
                g = elastic_constants(atoms, check=False).G
                error = abs(g - g_ref) / abs(g_ref)
            except ValueError as e:                           # UnstablePacking and kin
                error = f"{type(e).__name__}"
            out.append((ratio, changed, error))
    atoms.positions = base
    return g_ref, out


class ModuliTolerance(Study):

    @classmethod
    def arguments(cls, p):
        p.add_argument("--sizes", default="64,128")
        p.add_argument("--pressures", default="1e-6,1e-4,1e-3,1e-2,3e-2")
        p.add_argument("--seeds", default="1,2")
        p.add_argument("--perturbations", type=int, default=2,
                       help="random directions per packing (default 2)")

    @classmethod
    def smoke(cls, o):
        o.sizes, o.pressures, o.seeds, o.perturbations = "32", "1e-2", "1", 1

    def run(self):
        o = self.options
        rng = np.random.default_rng(0)
        packings, states = [], []
        for n in map(int, o.sizes.split(",")):
            for p in map(float, o.pressures.split(",")):
                for seed in map(int, o.seeds.split(",")):
                    atoms, after_jam = packing(n, p, seed)
                    g_ref, errors = perturbed_errors(atoms, o.perturbations, rng)
                    self.log(f"N={n} p={p:g} seed={seed}: after jam {after_jam:.3g}, G {g_ref:.4g}")
                    packings.append({"n": n, "pressure": p, "seed": seed, "G": g_ref,
                                     "ratio_after_jam": after_jam})
                    states += [dict(n=n, pressure=p, seed=seed, ratio=r, changed=c, error=e)
                               for r, c, e in errors]
        return {"packings": packings, "states": states}

    def report(self, results):
        jams = [p["ratio_after_jam"] for p in results["packings"]]
        moduli = ", ".join(f"{p['G']:.3g}" for p in results["packings"])
        lines = [f"{len(results['packings'])} packings; the residual ratio after `jam`: median "
                 f"{np.median(jams):.2g}, range {min(jams):.2g}-{max(jams):.2g}; G (reference): "
                 f"{moduli}", "",
                 "| residual / median force | states | median relative error of G | 90th "
                 "percentile | largest | failed | contacts changed | largest error, contacts "
                 "unchanged |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
        # a ratio of exactly 0 from a moved packing: no contact left between backbone discs
        rows = [("no contact left", lambda r: r == 0.0)] + [
            (f"{lo:g} to {hi:g}", lambda r, lo=lo, hi=hi: r > 0.0 and lo <= r < hi)
            for lo, hi in zip(BINS[:-1], BINS[1:])]
        for label, test in rows:
            inside = [s for s in results["states"] if test(s["ratio"])]
            if not inside:
                continue
            errors = [s["error"] for s in inside if not isinstance(s["error"], str)]
            failed = len(inside) - len(errors)
            med = f"{np.median(errors):.2g}" if errors else "-"
            p90 = f"{np.quantile(errors, 0.9):.2g}" if errors else "-"
            top = f"{max(errors):.2g}" if errors else "-"
            same = [s["error"] for s in inside
                    if not s["changed"] and not isinstance(s["error"], str)]
            changed = sum(s["changed"] for s in inside)
            top_same = f"{max(same):.2g}" if same else "-"
            lines.append(f"| {label} | {len(inside)} | {med} | {p90} | {top} | {failed} | "
                         f"{changed} | {top_same} |")
        return "\n".join(lines)


STUDY = ModuliTolerance

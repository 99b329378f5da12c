"""Speed versus error of list strategies along a realistic trajectory.

Trajectory (recorded once with ase_granular.optimize.FIRE and an observer,
so every configuration the calculator saw is a snapshot, in order):

- ``relax``: ``random_packing(n, 0.90)`` minimised to fmax = 1e-8;
- ``shear``: from there, ``strain_steps`` steps of simple shear 1e-3
  (``set_cell(..., scale_atoms=True)``), each followed by ``fire_steps`` FIRE
  steps at fixed cell (the "few FIRE steps" quasistatic protocol); the
  shear is ``ase_granular.shear.apply_shear``.

Strategies, each with its own state, are replayed along the snapshots in
order, interleaved snapshot by snapshot; each call (E + F + S) is timed
alone, the state load before it is not:

1. ``rebuild``: GranularCalculator(skin=0), a fresh list at every call;
2. ``cached``: GranularCalculator() (default skin, exact reuse bound);
3. ``naive_tol0.1`` / ``naive_tol0.2``: :class:`naive.NaiveVerlet`, list cutoff
   sigma + 0.1 mean diameters, reuse while the largest displacement is under
   0.1 / 0.2 mean diameters, minimum-image pair vectors;
4. ``kernel64``: :class:`Direct`, strategy 2's list with the package's E+F+S
   kernel called directly (no ASE property calls).

(The float32 row of docs/performance.md's table, a rejected experiment, was
measured with a float32 copy of the kernel that has left the benchmarks;
its stamp names the commit that had it.)

Errors are measured two ways: against tests/reference.py ``brute_force`` at
``refs`` evenly spaced snapshots per phase (independent of the package), and
against strategy 1 at every snapshot (strategy 1 is checked against the
brute force at the reference snapshots, so this covers the whole trajectory,
and shows when contacts are missed).
"""
import time

import numpy as np

from ase_granular import kernels
from ase_granular.analysis import mean_diameter, pressure
from ase_granular.optimize import FIRE
from ase_granular.cell import apply_shear

from .naive import NaiveVerlet
from .systems import brute_force, packing, with_calculator

MARGIN = 0.1            # naive list cutoff: sigma + MARGIN mean diameters
TOLERANCES = (0.1, 0.2)  # naive reuse tolerances, mean diameters


# ------------------------------------------------------------ trajectory
def record(n, strain_steps, fire_steps, relax_fmax=1e-8, max_relax_steps=50_000):
    """Snapshots ``[(positions, cell)]``, the index where the shear starts, a force scale.

    The force scale is the typical contact force ``p * mean diameter`` (p the
    2D pressure) of the relaxed packing, to read the force errors against.
    """
    atoms = with_calculator(packing(n, tilt=0.0))
    snaps = []

    def observe():
        snaps.append((atoms.positions.copy(), atoms.cell.array.copy()))

    def run(fmax, steps):
        opt = FIRE(atoms, logfile=None)
        opt.attach(observe, interval=1)
        opt.run(fmax=fmax, steps=steps)

    run(relax_fmax, max_relax_steps)
    shear_start = len(snaps)
    force_scale = pressure(atoms) * mean_diameter(atoms)
    reference = atoms.cell.array.copy()
    for step in range(1, strain_steps + 1):
        apply_shear(atoms, step * 1e-3, reference)
        run(1e-30, fire_steps)
    return snaps, shear_start, force_scale


# ------------------------------------------------------------ strategies
class Ours:
    """GranularCalculator through ASE on its own Atoms."""

    def __init__(self, key, atoms0, **calc_kwargs):
        self.key = key
        self.atoms = with_calculator(atoms0, **calc_kwargs)

    def load(self, positions, cell):
        self.atoms.arrays["positions"][...] = positions
        if not np.array_equal(self.atoms.cell.array, cell):
            self.atoms.set_cell(cell)

    def compute(self):
        a = self.atoms
        return a.get_forces(), a.get_stress(), a.get_potential_energy()

    def contacts(self):
        return int(kernels.contact_mask(self.atoms.calc.pair_view(self.atoms)).sum())

    @property
    def builds(self):
        nl = self.atoms.calc.neighbour_list
        return 0 if nl is None else nl.builds


class Direct(Ours):
    """Strategy 2's list, then the package's E+F+S kernel called directly."""

    def __init__(self, key, atoms0):
        super().__init__(key, atoms0)
        self.volume = abs(np.linalg.det(self.atoms.cell.array))

    def load(self, positions, cell):
        super().load(positions, cell)
        self.volume = abs(np.linalg.det(self.atoms.cell.array))   # untimed, as the load

    def compute(self):
        e, f, s = kernels.energy_forces_stress(self.atoms.calc.pair_view(self.atoms),
                                               self.volume)
        return f, s, e


class Naive:
    """:class:`naive.NaiveVerlet` with the reuse tolerance in mean diameters."""

    def __init__(self, key, atoms0, tolerance):
        d = mean_diameter(atoms0)
        self.key = key
        self.verlet = NaiveVerlet(atoms0.arrays["radius"], MARGIN * d, tolerance * d)
        self.state = None
        self._contacts = 0

    def load(self, positions, cell):
        self.state = (positions, cell)

    def compute(self):
        e, f, s, self._contacts = self.verlet(*self.state)
        return f, s, e

    def contacts(self):
        return self._contacts

    @property
    def builds(self):
        return self.verlet.builds


def strategies(atoms0):
    return [Ours("rebuild", atoms0, skin=0.0), Ours("cached", atoms0)] + [
        Naive(f"naive_tol{t}", atoms0, t) for t in TOLERANCES] + [
        Direct("kernel64", atoms0)]


# ------------------------------------------------------------ errors
class ErrorTally:
    """Largest errors of one strategy against some truth, over the snapshots compared."""

    def __init__(self):
        self.compared = 0
        self.rel_energy = self.force = self.stress = 0.0
        self.max_missed = self.snapshots_missing = 0
        self.first_miss = None

    def add(self, index, got, truth):
        (f, s, e, c), (tf, ts, te, tc) = got, truth
        self.compared += 1
        self.rel_energy = max(self.rel_energy, float(abs(e - te) / abs(te)))
        self.force = max(self.force, float(np.abs(f - tf).max()))
        self.stress = max(self.stress, float(np.abs(s - ts).max()))
        missed = int(tc - c)
        if missed > 0:
            self.snapshots_missing += 1
            self.first_miss = index if self.first_miss is None else self.first_miss
        self.max_missed = max(self.max_missed, missed)

    def as_dict(self):
        return dict(vars(self))


def reference_truth(bf, positions, cell, radii):
    r = bf(positions, cell, radii)
    return r["forces"], r["stress"], r["energy"], r["contacts"]


def reference_indices(start, stop, count):
    return set(np.linspace(start, stop - 1, min(count, stop - start)).astype(int).tolist())


# ------------------------------------------------------------ replay
def replay(snaps, shear_start, atoms0, refs):
    """Replay every strategy along the snapshots; per phase: times, builds, errors."""
    bf = brute_force()
    radii = atoms0.arrays["radius"]
    strats = strategies(atoms0)
    phases = {"relax": (0, shear_start), "shear": (shear_start, len(snaps))}
    out = {}
    for phase, (start, stop) in phases.items():
        check = reference_indices(start, stop, refs)
        times = {s.key: [] for s in strats}
        vs_ref = {s.key: ErrorTally() for s in strats}
        vs_rebuild = {s.key: ErrorTally() for s in strats[1:]}
        builds0 = {s.key: s.builds for s in strats}
        for k in range(start, stop):
            positions, cell = snaps[k]
            truth = reference_truth(bf, positions, cell, radii) if k in check else None
            exact = None
            for s in strats:
                s.load(positions, cell)
                t0 = time.perf_counter()
                f, st, e = s.compute()
                times[s.key].append(time.perf_counter() - t0)
                got = (f, st, e, s.contacts())
                if exact is None:
                    exact = got
                else:
                    vs_rebuild[s.key].add(k - start, got, exact)
                if truth is not None:
                    vs_ref[s.key].add(k - start, got, truth)
        out[phase] = {"snapshots": stop - start, "strategies": {
            s.key: {"median_call_s": float(np.median(times[s.key])),
                    "builds": s.builds - builds0[s.key],
                    "vs_brute_force": vs_ref[s.key].as_dict(),
                    "vs_rebuild": vs_rebuild[s.key].as_dict() if s.key in vs_rebuild else None}
            for s in strats}}
    return out


def measure(n, strain_steps, fire_steps, refs, max_relax_steps=50_000):
    snaps, shear_start, force_scale = record(n, strain_steps, fire_steps,
                                             max_relax_steps=max_relax_steps)
    atoms0 = packing(n, tilt=0.0)
    result = replay(snaps, shear_start, atoms0, refs)
    result["setup"] = {"n": n, "strain_steps": strain_steps, "fire_steps_per_strain": fire_steps,
                       "reference_snapshots_per_phase": refs, "naive_margin": MARGIN,
                       "typical_contact_force": force_scale,
                       "naive_tolerances": list(TOLERANCES),
                       "max_relax_steps": max_relax_steps}
    return result

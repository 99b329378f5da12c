"""List builds and total time against the Verlet skin, in two realistic workloads.

(a) relaxation: ``random_packing(n, 0.90)`` minimised with
    ase_granular.optimize.FIRE to fmax = 1e-8;
(b) quasistatic shear: from the relaxed packing of (a) (relaxed once, shared
    by all skins), ``strain_steps`` steps of simple shear ``strain``
    (``ase_granular.shear.apply_shear``: the tilt grows by ``strain * H``),
    each followed by a relaxation at fixed cell to the package's usual
    tolerance, fmax = 1e-4 * p * mean diameter (p the 2D pressure of the
    relaxed start), as ase_granular's AQS workflow does.

Every skin has its own Atoms and calculator.  The skins are interleaved:
(a) runs all of them in chunks of ``chunk`` FIRE steps in turn, (b) applies
each strain step to all of them in turn, so that machine noise hits every
skin alike.  Reported per skin: list builds, FIRE steps, wall time, the part
of it spent in ``NeighbourList.rebuild`` (instrumented on the instance:
``update`` calls ``self.rebuild``) and the list length per disc.
"""
import time

from ase_granular import relax
from ase_granular.analysis import mean_diameter, pressure
from ase_granular.optimize import FIRE
from ase_granular.cell import apply_shear

from .systems import packing, with_calculator
from .timing import interleaved_runs


class SkinRun:
    """One skin's Atoms and tallies (seconds, FIRE steps, builds, seconds in builds)."""

    def __init__(self, atoms0, fraction):
        self.fraction = fraction
        self.atoms = with_calculator(atoms0, skin=fraction * mean_diameter(atoms0))
        self.atoms.get_forces()                       # the first build, not counted
        self.nl = self.atoms.calc.neighbour_list
        self.builds0 = self.nl.builds
        self.seconds = self.build_seconds = 0.0
        self.steps = 0
        self.timed_builds = 0
        self._instrument_builds()

    def _instrument_builds(self):
        build = self.nl.rebuild

        def timed_build(*args, **kwargs):
            t0 = time.perf_counter()
            out = build(*args, **kwargs)
            self.build_seconds += time.perf_counter() - t0
            self.timed_builds += 1
            return out
        self.nl.rebuild = timed_build

    def optimiser(self):
        return FIRE(self.atoms, logfile=None)

    def add(self, tally):
        self.seconds += tally["seconds"]
        self.steps += tally["steps"]

    def summary(self):
        builds = self.nl.builds - self.builds0
        if self.atoms.calc.neighbour_list is not self.nl or builds != self.timed_builds:
            raise RuntimeError(f"the build instrumentation missed builds: {builds} builds, "
                               f"{self.timed_builds} timed")
        return {"skin_over_mean_diameter": self.fraction, "builds": builds,
                "fire_steps": self.steps, "seconds": self.seconds,
                "build_seconds": self.build_seconds,
                "steps_per_build": self.steps / max(1, builds),
                "pairs_per_disc": self.nl.n_pairs / len(self.atoms)}


def relax_all(runs, fmax, chunk, max_steps=200_000):
    """A fresh FIRE for every run, all to ``fmax``, interleaved by chunks."""
    tallies = interleaved_runs({r.fraction: r.optimiser() for r in runs}, fmax, chunk, max_steps)
    for r in runs:
        r.add(tallies[r.fraction])


def relaxation(atoms0, fractions, fmax=1e-8, chunk=500):
    """Workload (a): FIRE from the random packing, skins interleaved by chunks."""
    runs = [SkinRun(atoms0, f) for f in fractions]
    relax_all(runs, fmax, chunk)
    return [r.summary() for r in runs]


def quasistatic_shear(relaxed, fractions, strain_steps, strain=1e-3, ftol=1e-4):
    """Workload (b): each strain step applied to every skin, each then relaxed in turn."""
    fmax = ftol * pressure(relaxed) * mean_diameter(relaxed)
    runs = [SkinRun(relaxed, f) for f in fractions]
    reference = relaxed.cell.array.copy()
    for step in range(1, strain_steps + 1):
        for r in runs:
            apply_shear(r.atoms, step * strain, reference)
        relax_all(runs, fmax, chunk=100_000, max_steps=100_000)
    return [r.summary() for r in runs], fmax


def measure(n, fractions, strain_steps):
    """Both workloads; the relaxed packing for (b) comes from one default-skin relaxation."""
    atoms0 = packing(n, tilt=0.0)
    relaxation_rows = relaxation(atoms0, fractions)
    relaxed = with_calculator(atoms0)
    relax(relaxed, 1e-8, optimizer_kwargs={}, steps=200_000)   # FIRE's default steps
    shear_rows, fmax = quasistatic_shear(relaxed, fractions, strain_steps)
    return {"n": n, "relaxation": relaxation_rows, "shear": shear_rows,
            "shear_fmax": fmax, "strain_steps": strain_steps, "strain": 1e-3,
            "recommended": recommend(relaxation_rows, shear_rows)}


def recommend(*workloads):
    """Two readings of the same rows: least total wall time, least summed relative time.

    The first weighs the workloads as they were run (here the shear
    dominates); the second gives each workload the same weight, by its time
    relative to that workload's best skin.
    """
    fractions = [row["skin_over_mean_diameter"] for row in workloads[0]]
    total = [sum(rows[k]["seconds"] for rows in workloads) for k in range(len(fractions))]
    relative = [sum(rows[k]["seconds"] / min(r["seconds"] for r in rows) for rows in workloads)
                for k in range(len(fractions))]
    return {"by_total_time": fractions[total.index(min(total))],
            "by_relative_time": fractions[relative.index(min(relative))],
            "total_seconds": dict(zip(map(str, fractions), total)),
            "relative_score": dict(zip(map(str, fractions), relative))}

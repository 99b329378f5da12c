"""FIRE time per step: ase_granular.optimize.FIRE vs ase.optimize.FIRE, same calculator.

Two measurements, each optimiser on its own copy with its own
GranularCalculator, both run with logfile=None:

- :func:`near_minimum` (every N): a relaxed packing (``random_packing(n,
  0.90, tilt 0.1)`` relaxed to fmax 1e-8 for n <= 4096; for larger n the
  relaxed 4096-disc packing repeated k x k times, which is a minimum too),
  with every disc then moved by Gaussian noise of 1e-3 mean diameters.  The
  list is built before timing; each round runs ``steps`` steps of each
  optimiser (``run(fmax=1e-30, ...)``, never converged), interleaved, and
  the figure is the median over rounds of seconds per step.  This is the
  steady cost of a step, list builds rare.
- :func:`full_relaxation` (small N): the whole relaxation from
  ``random_packing`` to fmax 1e-8, both optimisers interleaved in chunks of
  500 steps; seconds per step over the run, list builds included (most of
  them early, where discs move most).

The two optimisers follow the same algorithm step for step, so they rebuild
the list at about the same steps; the builds are reported.
"""
import functools
import time

import numpy as np
from ase.optimize import FIRE as AseFIRE

from ase_granular import relax
from ase_granular.analysis import mean_diameter
from ase_granular.optimize import FIRE

from .systems import jiggled, packing, with_calculator
from .timing import interleaved_blocks, interleaved_runs

OPTIMISERS = (("ours", FIRE), ("ase", AseFIRE))
TILE_FROM = 4096


def steps_for(n, quick):
    """Timed steps per round: about 0.3 M disc-steps (0.1 M quick), 3 to 300."""
    return int(max(3, min(300, (1e5 if quick else 3e5) / n)))


@functools.lru_cache(maxsize=None)
def relaxed_packing(n):
    """A minimum: relaxed directly (n <= 4096) or the relaxed 4096 packing repeated."""
    if n <= TILE_FROM:
        atoms = with_calculator(packing(n))
        relax(atoms, 1e-8, optimizer_kwargs={}, steps=200_000)   # FIRE's default steps
        atoms.calc = None
        return atoms
    k = int(round(np.sqrt(n / TILE_FROM)))
    if k * k * TILE_FROM != n:
        raise ValueError(f"n={n} is not 4096 times a square")
    return relaxed_packing(TILE_FROM).repeat((k, k, 1))


def near_minimum(n, rounds, quick, steps=None):
    """``{'ours': summary, 'ase': summary, 'steps_per_round', 'builds_while_timing'}``.

    ``steps`` per round, default :func:`steps_for`.
    """
    start = relaxed_packing(n).copy()
    start.positions = jiggled(start.positions, 1e-3 * mean_diameter(start), seed=7)
    steps = steps_for(n, quick) if steps is None else int(steps)
    optimisers, builds0 = {}, {}
    for key, cls in OPTIMISERS:
        atoms = with_calculator(start)
        atoms.get_forces()
        optimisers[key] = (atoms, cls(atoms, logfile=None))
        builds0[key] = atoms.calc.neighbour_list.builds

    def block(opt):
        def run():
            t0 = time.perf_counter()
            opt.run(fmax=1e-30, steps=steps)
            return time.perf_counter() - t0, steps
        return run

    out = interleaved_blocks({key: block(opt) for key, (_, opt) in optimisers.items()}, rounds)
    out["steps_per_round"] = steps
    out["builds_while_timing"] = {key: atoms.calc.neighbour_list.builds - builds0[key]
                                  for key, (atoms, _) in optimisers.items()}
    return out


def full_relaxation(n, fmax=1e-8, chunk=500, max_steps=50_000):
    """Seconds per step over a whole relaxation from random_packing, ours vs ASE's."""
    start = packing(n)
    atoms = {key: with_calculator(start) for key, _ in OPTIMISERS}
    tallies = interleaved_runs({key: cls(atoms[key], logfile=None) for key, cls in OPTIMISERS},
                               fmax, chunk, max_steps)
    for key, tally in tallies.items():
        tally["seconds_per_step"] = tally["seconds"] / max(1, tally["steps"])
        tally["builds"] = atoms[key].calc.neighbour_list.builds
    return tallies

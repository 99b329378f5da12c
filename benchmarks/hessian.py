"""Hessian assembly and the elastic-moduli solve against one forces + stress call.

A relaxed packing (``random_packing(n, 0.9)`` relaxed with the compiled FIRE
to fmax 1e-10) is nudged by 1e-13 before every call so that no cache answers;
``calc.get_hessian`` and ``atoms.get_forces(); atoms.get_stress()`` are timed
in interleaved rounds (medians).  The moduli (rattlers, affine terms, Hessian,
factorisation and solve: ``elastic_constants``) are timed once per round.
"""
import time


from ase_granular import elastic_constants
from ase_granular.optimize import FIRE

from .systems import packing, with_calculator
from .timing import interleaved_blocks


def measure(n, rounds):
    atoms = with_calculator(packing(n))
    t0 = time.perf_counter()
    FIRE(atoms, logfile=None).run(fmax=1e-10, steps=10 ** 7)
    relax_s = time.perf_counter() - t0
    start = atoms.positions.copy()
    calls = [0]

    def nudge():
        calls[0] += 1
        positions = start.copy()
        positions[:, 0] += 1e-13 * (calls[0] % 7 + 1)
        atoms.positions = positions

    def block(work, repeat):
        def run():
            seconds = 0.0
            for _ in range(repeat):
                nudge()
                t = time.perf_counter()
                work()
                seconds += time.perf_counter() - t
            return seconds, repeat
        return run

    def forces_stress():
        atoms.get_forces()
        atoms.get_stress()

    hessian = atoms.calc.get_hessian(atoms)
    elastic_constants(atoms)                       # warm up every compiled path
    out = interleaved_blocks({"hessian": block(lambda: atoms.calc.get_hessian(atoms), 10),
                              "forces_stress": block(forces_stress, 10),
                              "moduli": block(lambda: elastic_constants(atoms), 1)}, rounds)
    out.update(n=n, relax_s=relax_s, nonzeros=int(hessian.nnz))
    return out

"""Measurements that need a fresh process: Numba first-use time and peak memory.

Run by the suite (``suite.py``) as subprocesses, ``python -m benchmarks.probes ...`` with
this tree first on the path (each prints one JSON object on its last line):

``compile``
    Time to import the package, then the first and the second call of each
    compiled path on 64 discs (E, E+F, E+F+S, per-disc E+S, a FIRE run), a
    position change before each call.  First minus second call is the
    first-use cost (compilation when NUMBA_CACHE_DIR is empty, loading the
    cache when it is warm).  Run twice with the same fresh NUMBA_CACHE_DIR:
    cold, then warm.

``memory N ours|matscipy``
    Peak extra resident memory of a first E+F+S at N discs: import, warm the
    kernels on 64 discs (the suite first runs ``warm`` so that
    they load from a warm cache: an in-process compilation would leave
    hundreds of MB of freed heap resident, which a later allocation can reuse
    unseen; ``warm_up_s`` and ``suspect`` report it), create the Atoms, reset
    the peak-RSS counter (``/proc/self/clear_refs`` = 5, so temporaries of
    the set-up do not hide what follows) and read the peak RSS (VmHWM, see
    :func:`_max_rss_bytes`); then ``get_forces()`` + ``get_stress()`` with a
    fresh GranularCalculator (``ours``) or matscipy's ``neighbour_list('ijS')``
    alone with our cutoffs (``matscipy``), and read it again.  Reports bytes
    per disc (and ``ru_maxrss`` for the record).
"""
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

T_START = time.perf_counter()


def _max_rss_bytes():
    """Peak RSS of this process's address space: VmHWM (falls back to ru_maxrss).

    ``ru_maxrss`` is not used first: Linux keeps in it the peak of the
    address space replaced at exec, i.e. the parent's RSS at fork time, so a
    probe started from a 300 MB benchmark process would read >= 300 MB
    whatever it does.  VmHWM is the same peak for this address space only.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return _ru_maxrss_bytes()


def _ru_maxrss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB


def _reset_peak():
    """Reset the peak RSS to the current RSS; False where the kernel does not allow it."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def compile_probe():
    """First use of each entry point, in this order (each one compiles what the earlier ones
    did not): energy, forces, stress, per-disc values, the compiled FIRE, the Hessian,
    the elastic constants (of a relaxed packing), Newton (from a perturbed minimum)."""
    import numpy as np
    from ase_granular import GranularCalculator, elastic_constants, random_packing
    from ase_granular.optimize import FIRE, Newton, fire_parameters
    import_s = time.perf_counter() - T_START
    atoms = random_packing(64, 0.9, tilt=0.1, seed=1)
    atoms.calc = GranularCalculator()

    def relaxed():
        assert FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=1e-11,
                                                                       steps=100_000)
        return atoms

    def newton():
        atoms.positions[:, :2] += np.random.default_rng(0).normal(0.0, 1e-5, (len(atoms), 2))
        Newton(atoms, logfile=None).run(fmax=1e-11, steps=200)

    paths = {
        "E": lambda: atoms.get_potential_energy(),
        "E+F": lambda: atoms.get_forces(),
        "E+F+S": lambda: (atoms.get_forces(), atoms.get_stress()),
        "per-disc E+S": lambda: (atoms.get_potential_energies(), atoms.get_stresses()),
        "FIRE": lambda: FIRE(atoms, logfile=None).run(fmax=1e-30, steps=3),
        "Hessian": lambda: atoms.calc.get_hessian(atoms),
        "elastic constants": lambda: elastic_constants(relaxed()),
        "Newton": newton,
    }
    calls = {name: [] for name in paths}
    for _ in range(2):
        for name, fn in paths.items():
            atoms.positions[:, 0] += 1e-6 * np.arange(len(atoms)) / len(atoms)
            t0 = time.perf_counter()
            fn()
            calls[name].append(time.perf_counter() - t0)
    first_use = {name: c[0] - c[1] for name, c in calls.items()}
    return {"import_s": import_s, "first_call_s": {n: c[0] for n, c in calls.items()},
            "second_call_s": {n: c[1] for n, c in calls.items()},
            "first_use_s": first_use, "first_use_total_s": sum(first_use.values())}


def warm_probe():
    """E+F+S on 64 discs: compiles into (or loads from) the Numba cache; returns seconds."""
    from ase_granular import GranularCalculator, random_packing
    t0 = time.perf_counter()
    small = random_packing(64, 0.9, tilt=0.1, seed=1)
    small.calc = GranularCalculator()
    small.get_forces(), small.get_stress()
    return {"warm_up_s": time.perf_counter() - t0}


def memory_probe(n, what):
    import gc
    from ase_granular import random_packing, GranularCalculator
    warm_up_s = warm_probe()["warm_up_s"]
    atoms = random_packing(n, 0.9, tilt=0.1, seed=2)
    gc.collect()
    before_raw = _max_rss_bytes()
    reset = _reset_peak()
    before = _max_rss_bytes()
    t0 = time.perf_counter()
    if what == "ours":
        atoms.calc = GranularCalculator()
        atoms.get_forces(), atoms.get_stress()
    else:
        from matscipy.neighbours import neighbour_list
        skin = 0.4 * atoms.arrays["radius"].mean()
        neighbour_list("ijS", positions=atoms.positions, cell=atoms.cell.array, pbc=atoms.pbc,
                       cutoff=atoms.arrays["radius"] + 0.5 * skin)
    seconds = time.perf_counter() - t0
    after = _max_rss_bytes()
    return {"n": n, "what": what, "peak_reset": reset, "peak_before_bytes": before,
            "ru_maxrss_bytes": _ru_maxrss_bytes(),
            "peak_before_reset_bytes": before_raw, "peak_after_bytes": after,
            "extra_bytes_per_disc": (after - before) / n,
            "extra_bytes_per_disc_without_reset": (after - before_raw) / n,
            "seconds": seconds, "warm_up_s": warm_up_s,
            "suspect": warm_up_s > 1.0 or after == before}


# ------------------------------------------------------------ parent side
def _run(args, env=None):
    """Run this module with ``args`` in a fresh interpreter; return its JSON result."""
    env = dict(os.environ if env is None else env)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    proc = subprocess.run([sys.executable, "-m", "benchmarks.probes", *args], env=env,
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def compile_cold_warm(fresh_cache=True):
    """The compile probe with a fresh empty NUMBA_CACHE_DIR (cold), then again (warm).

    ``fresh_cache=False`` (the smoke run) runs it once on the existing cache
    instead: the same code path without minutes of compilation; ``cold`` and
    ``warm`` are then that one run and ``cache_files_written`` is None.
    """
    if not fresh_cache:
        once = _run(["compile"])
        return {"cold": once, "warm": once, "cache_files_written": None, "fresh_cache": False}
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = _run(["compile"], env)
        files = sum(len(f) for _, _, f in os.walk(cache))
        warm = _run(["compile"], env)
    return {"cold": cold, "warm": warm, "cache_files_written": files, "fresh_cache": True}


def peak_memory(n, what, warm_first=True):
    """Peak extra RSS per disc of a first E+F+S (``ours``) or matscipy's list alone.

    ``warm_first=False`` skips the separate warming process (the smoke run:
    the memory probe warms the kernels itself, and its figure does not matter).
    """
    if warm_first:
        _run(["warm"])
    return _run(["memory", str(n), what])


if __name__ == "__main__":
    if sys.argv[1] == "compile":
        result = compile_probe()
    elif sys.argv[1] == "warm":
        result = warm_probe()
    else:
        result = memory_probe(int(sys.argv[2]), sys.argv[3])
    print(json.dumps(result))

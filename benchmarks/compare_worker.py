"""The measuring side of ``compare.py``: one case, under one source tree, JSON on stdout.

    PYTHONPATH=<tree> python benchmarks/compare_worker.py <case> --tree <tree> --data <dir>

``python -m benchmarks.compare`` runs this file as a subprocess for every measurement, with
``PYTHONPATH=<tree>`` so that ``ase_granular`` comes from that tree (checked:
the worker fails if it does not).  It is a script on purpose and imports
nothing from the benchmarks: the benchmarks of the tree under test may not
even exist, and nothing but the tree's ``ase_granular`` may be timed.  Only
the public API is used (the top level and its namespaces), through the
import paths of both sides of the redesign (:func:`newton_class`,
:func:`sweep_module`, :func:`fire_parameters_function`).

Cases (the numbering of ``compare.py``'s table):

- ``prepare``: relax and jam the shared systems once (the old tree) and save
  them in ``--data``, so that both trees time the same configurations;
- ``warm``: compile (or load from numba's cache) every path on small systems;
- ``forces`` (1), ``fire`` (2), ``hessian`` (3), ``rebuild`` (5): as
  ``compare.py``'s docstring says;
- ``elastic`` (6): ``ase_granular.elastic_constants(atoms)`` on the N = 1024
  packing jammed at p = 1e-3, ms per call;
- ``newton`` (7): one AQS step of 1e-6 of the N = 1024 packing jammed at
  p = 1e-5 (the ``newton`` study's case 4), Newton from the affine
  state to max|F_i| < 1e-12, s per relaxation (a fresh copy and calculator
  each time, the list build included);
- ``aqs_fire``, ``aqs_newton`` (8): ``quasistatic_shear(atoms, 20 * 1e-4,
  1e-4, fmax=1e-12, optimizer=None or Newton)`` from the N = 1024 packing at
  p = 1e-3 (the ``newton`` study's chain), s for the 20 steps;
- ``sweep`` (9): ``run_sweep(Sweep("shear", {"seed": 0..15}, {"n": 64}),
  <fresh folder>, client="serial")``, s for the 16 tasks;
- ``answers``: the figures of ``compare.py --same-answers``: the AQS curves
  of both optimisers, every field of ``elastic_constants``' result, and the
  sweep's records without their time fields (the packings as file hashes).
"""
import argparse
import dataclasses
import gc
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PHI, TILT, SEED = 0.9, 0.1, 1
SMALL_N, LARGE_N = 1024, 16384
RELAX_FMAX = {SMALL_N: 1e-6, LARGE_N: 1e-3}
MOVE = 1e-4                 # size of the untimed moves, in mean diameters
FIRE_STEPS = 300
TIMED_SECONDS, QUICK_SECONDS = 2.0, 1.0   # least timed time per figure and round
FMAX = 1e-12                              # the Newton and AQS studies' tolerance
# the jammed systems: name -> (N, seed, pressure), benchmarks.systems.jammed's recipe
JAMMED = {"jammed_p1e-3": (SMALL_N, 7, 1e-3), "jammed_p1e-5": (SMALL_N, 3, 1e-5),
          "jammed_small": (64, 1, 1e-3)}
NEWTON_STRAIN = 1e-6        # 0.1 p at p = 1e-5
AQS_STEPS, AQS_STRAIN_STEP = 20, 1e-4
SWEEP_TASKS, SWEEP_N = 16, 64
TIME_KEYS = ("seconds", "time", "elapsed", "wall", "date", "timestamp")


# ------------------------------------------------------------------ imports
def import_checked(tree, announce=False):
    """Import ase_granular, fail unless it comes from ``tree``; return its file."""
    import ase_granular
    module = Path(ase_granular.__file__).resolve()
    if not module.is_relative_to(Path(tree).resolve()):
        sys.exit(f"ase_granular imported from {module}, not from the tree {tree}")
    if announce:
        print(f"[{tree}] ase_granular.__file__ = {ase_granular.__file__}", file=sys.stderr)
    return str(module)


def fire_parameters_function():
    """``fire_parameters``: in ``optimize`` after the redesign, ``jamming`` before it."""
    try:
        from ase_granular.optimize import fire_parameters
    except ImportError:
        from ase_granular.jamming import fire_parameters
    return fire_parameters


def newton_class():
    """``Newton``: ``ase_granular.optimize.Newton`` after the redesign, ``.newton`` before."""
    try:
        from ase_granular.optimize import Newton
    except ImportError:
        from ase_granular.newton import Newton
    return Newton


def sweep_module():
    """The module of ``Sweep`` and ``run_sweep``: ``ase_granular.sweep`` after the redesign,
    ``ase_granular.ensemble`` before (a failure inside an existing module is not hidden)."""
    import importlib
    from pathlib import Path

    import ase_granular
    # by the tree's own files: an editable install's finder may supply a module of
    # another tree (``ase_granular.sweep`` from the installed checkout) to an old tree
    here = Path(ase_granular.__file__).parent
    name = "sweep" if (here / "sweep" / "__init__.py").exists() else "ensemble"
    module = importlib.import_module(f"ase_granular.{name}")
    if Path(module.__file__).resolve().parents[1 if name == "sweep" else 0] != here.resolve():
        raise RuntimeError(f"ase_granular.{name} came from {module.__file__}, not from {here}")
    return module


def shear_function(name):
    """``apply_shear`` or ``wrap_positions``: in ``ase_granular.cell`` since the solver
    redesign, in ``ase_granular.shear`` before it."""
    import ase_granular.cell
    if hasattr(ase_granular.cell, name):
        return getattr(ase_granular.cell, name)
    import ase_granular.shear
    return getattr(ase_granular.shear, name)


def api_paths():
    """Where the moving names came from in this tree (shown in the results)."""
    return {"Newton": f"{newton_class().__module__}.Newton",
            "Sweep": f"{sweep_module().__name__}.Sweep"}


# ------------------------------------------------------------------ systems
def relaxed_packing(n, fmax):
    """``random_packing(n, 0.9, tilt=0.1, seed=1)`` relaxed by FIRE to ``fmax``."""
    from ase_granular import GranularCalculator, random_packing
    from ase_granular.optimize import FIRE
    atoms = random_packing(n, PHI, tilt=TILT, seed=SEED)
    atoms.calc = GranularCalculator()
    FIRE(atoms, logfile=None, **fire_parameters_function()(atoms)).run(fmax=fmax, steps=1_000_000)
    return atoms


def jammed_packing(n, seed, pressure):
    """``benchmarks.systems.jammed``, which this script may not import (it runs under the
    tree being measured): ``random_packing(n, 0.84, seed)``, ``jam`` to ``pressure``,
    FIRE to max|F_i| < 1e-12, wrapped into the cell."""
    from ase_granular import GranularCalculator, jam, random_packing
    from ase_granular.optimize import FIRE
    wrap_positions = shear_function("wrap_positions")
    atoms = random_packing(n, 0.84, seed=seed)
    atoms.calc = GranularCalculator()
    jam(atoms, pressure)
    if not FIRE(atoms, logfile=None, **fire_parameters_function()(atoms)).run(
            fmax=FMAX, steps=10**7):
        sys.exit(f"FIRE did not relax the jammed packing {n, seed, pressure} to {FMAX}")
    wrap_positions(atoms)
    return atoms


def save(data, name, atoms):
    np.savez(Path(data) / f"{name}.npz", positions=atoms.get_positions(),
             cell=atoms.cell.array, radius=atoms.arrays["radius"], n=len(atoms))


def load(data, name):
    """The saved system ``name`` (cell, positions, radii) with a fresh GranularCalculator."""
    from ase_granular import GranularCalculator, random_packing
    saved = np.load(Path(data) / f"{name}.npz")
    atoms = random_packing(int(saved["n"]), 0.5)      # the package's kind of Atoms
    atoms.set_cell(saved["cell"])
    atoms.set_positions(saved["positions"])
    atoms.arrays["radius"] = saved["radius"].copy()
    atoms.calc = GranularCalculator()
    return atoms


def nearby_positions(atoms, count=8):
    """``count`` position sets within ~``MOVE`` mean diameters of ``atoms``' positions."""
    scale = MOVE * 2.0 * float(atoms.arrays["radius"].mean())
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(count):
        p = atoms.get_positions()
        p[:, :2] += rng.normal(scale=scale, size=(len(p), 2))
        frames.append(p)
    return frames


# ------------------------------------------------------------------ timing
def timed_batches(run, batch, min_calls, min_seconds, prepare=None):
    """Time calls of ``run()`` in batches of ``batch``; return one array of seconds per batch.

    Batches go on until there are at least ``min_calls`` calls and
    ``min_seconds`` of timed calls, so that a round's calls spread over a
    couple of seconds.  ``prepare(i)`` runs untimed before call ``i``.
    """
    batches, calls, total = [], 0, 0.0
    gc.collect()
    while calls < min_calls or total < min_seconds:
        out = np.empty(batch)
        for j in range(batch):
            if prepare is not None:
                prepare(calls + j)
            t0 = time.perf_counter()
            result = run()
            out[j] = time.perf_counter() - t0
            del result          # freeing a large result stays outside the clock
        batches.append(out)
        calls += batch
        total += float(out.sum())
    return batches


def figures(key, batches, scale):
    """``key``: median over all calls; ``key_best``: the least batch median (scaled)."""
    calls = np.concatenate(batches)
    return {key: scale * float(np.median(calls)),
            f"{key}_best": scale * float(min(np.median(b) for b in batches)),
            f"{key}_calls": int(len(calls))}


def timed_seconds(args):
    return QUICK_SECONDS if args.quick else TIMED_SECONDS


# ------------------------------------------------------------------ setup cases
def worker_prepare(args):
    """Relax and jam the systems once and save them for every worker of both trees."""
    made = {f"relaxed_{n}": (lambda n=n, fmax=fmax: relaxed_packing(n, fmax))
            for n, fmax in RELAX_FMAX.items()}
    made.update({name: (lambda spec=spec: jammed_packing(*spec)) for name, spec in JAMMED.items()})
    for name, make in made.items():
        t0 = time.perf_counter()
        atoms = make()
        save(args.data, name, atoms)
        print(f"{name}: N = {len(atoms)}, max |F| = {np.abs(atoms.get_forces()).max():.2g} "
              f"in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return {}


def worker_warm(args):
    """Compile (or load from numba's cache) every path of the cases, on small systems."""
    from ase_granular import GranularCalculator, elastic_constants
    atoms = relaxed_packing(64, 1e-6)
    atoms.get_forces()
    atoms.get_stress()
    atoms.calc.get_hessian(atoms)
    atoms.calc = GranularCalculator()
    atoms.get_forces()
    small = jammed_packing(*JAMMED["jammed_small"])
    elastic_constants(small)
    for optimizer in (None, newton_class()):
        atoms = small.copy()
        atoms.calc = GranularCalculator()
        aqs(atoms, optimizer, 3)
    run_sweep_once(1)
    return {}


def warm_small(args, run):
    """Load the compiled paths of ``run(atoms)`` in this process, on the 64-disc packing."""
    run(load(args.data, "jammed_small"))


# ------------------------------------------------------------------ cases 1-5
def worker_forces(args):
    """Case 1: get_forces + get_stress with a cached list, us per call."""
    atoms = load(args.data, f"relaxed_{SMALL_N}")
    frames = nearby_positions(atoms)

    def move(i):
        atoms.set_positions(frames[i % len(frames)])

    def call():
        atoms.get_forces()
        atoms.get_stress()

    timed_batches(call, 50, 50, 0.0, move)
    batches = timed_batches(call, 100, 500 if args.quick else 2000, timed_seconds(args), move)
    return figures("forces_stress_us", batches, 1e6)


def worker_fire(args):
    """Case 2: FIRE steps from a relaxed packing, us per step (a batch: one run)."""
    from ase_granular.optimize import FIRE
    atoms = load(args.data, f"relaxed_{SMALL_N}")
    start = atoms.get_positions()
    params = fire_parameters_function()(atoms)
    current, steps = [], set()

    def fresh_fire(i):
        if current:
            steps.add(current.pop().nsteps)
        atoms.set_positions(start)
        atoms.get_forces()      # the list is up to date before the clock starts
        current.append(FIRE(atoms, logfile=None, **params))

    def run():
        current[-1].run(fmax=1e-14, steps=FIRE_STEPS)

    timed_batches(run, 1, 2, 0.0, fresh_fire)
    batches = timed_batches(run, 1, 3 if args.quick else 10, timed_seconds(args), fresh_fire)
    steps.add(current.pop().nsteps)
    if steps != {FIRE_STEPS}:
        sys.exit(f"FIRE runs took {sorted(steps)} steps, not {FIRE_STEPS} (converged?)")
    return figures("fire_step_us", batches, 1e6 / FIRE_STEPS)


def worker_hessian(args):
    """Case 3: the Hessian at N = 16384, ms per call."""
    atoms = load(args.data, f"relaxed_{LARGE_N}")
    atoms.get_forces()

    def call():
        return atoms.calc.get_hessian(atoms)

    timed_batches(call, 2, 2, 0.0)
    batches = timed_batches(call, 2, 5 if args.quick else 20, timed_seconds(args))
    return figures("hessian_ms", batches, 1e3)


def worker_rebuild(args):
    """Case 5: fresh calculator + get_forces vs cached get_forces, N = 16384, ms."""
    from ase_granular import GranularCalculator
    atoms = load(args.data, f"relaxed_{LARGE_N}")
    frames = nearby_positions(atoms, count=4)

    def fresh(i):
        atoms.set_positions(frames[i % len(frames)])
        atoms.calc = GranularCalculator()

    def move(i):
        atoms.set_positions(frames[i % len(frames)])

    timed_batches(atoms.get_forces, 1, 1, 0.0, fresh)
    out = figures("fresh_forces_ms", timed_batches(
        atoms.get_forces, 1, 3 if args.quick else 10, timed_seconds(args), fresh), 1e3)
    timed_batches(atoms.get_forces, 3, 3, 0.0, move)
    out.update(figures("cached_forces_ms", timed_batches(
        atoms.get_forces, 10, 10 if args.quick else 30, timed_seconds(args) / 2, move), 1e3))
    for suffix in ("", "_best"):
        out[f"rebuild_ms{suffix}"] = out[f"fresh_forces_ms{suffix}"] - \
            out[f"cached_forces_ms{suffix}"]
    return out


# ------------------------------------------------------------------ cases 6-9
def worker_elastic(args):
    """Case 6: ``elastic_constants`` of the N = 1024 packing at p = 1e-3, ms per call."""
    from ase_granular import elastic_constants
    atoms = load(args.data, "jammed_p1e-3")
    atoms.get_forces()

    def call():
        return elastic_constants(atoms)

    timed_batches(call, 2, 2, 0.0)
    batches = timed_batches(call, 5, 10 if args.quick else 40, timed_seconds(args))
    return figures("elastic_ms", batches, 1e3)


def worker_newton(args):
    """Case 7: Newton after one AQS step of 1e-6 at p = 1e-5 (N = 1024), s per relaxation."""
    from ase_granular import GranularCalculator
    apply_shear = shear_function("apply_shear")
    Newton = newton_class()
    base = load(args.data, "jammed_p1e-5")
    apply_shear(base, NEWTON_STRAIN, base.cell.array.copy())
    current, unconverged = [], []

    def fresh(i):
        atoms = base.copy()
        atoms.calc = GranularCalculator()
        current[:] = [atoms]

    def run():
        if not Newton(current[0], logfile=None).run(fmax=FMAX, steps=10_000):
            unconverged.append(1)

    warm_small(args, lambda atoms: Newton(atoms, logfile=None).run(fmax=FMAX, steps=100))
    timed_batches(run, 1, 2, 0.0, fresh)
    batches = timed_batches(run, 5, 10 if args.quick else 30, timed_seconds(args), fresh)
    if unconverged:
        sys.exit(f"Newton did not reach {FMAX} in {len(unconverged)} runs")
    return figures("newton_s", batches, 1.0)


def aqs(atoms, optimizer, steps=AQS_STEPS):
    """``quasistatic_shear`` for ``steps`` steps of 1e-4 to max|F_i| < 1e-12; its records."""
    from ase_granular import quasistatic_shear
    return quasistatic_shear(atoms, steps * AQS_STRAIN_STEP, AQS_STRAIN_STEP, fmax=FMAX,
                             optimizer=optimizer, progress=False)


def aqs_case(args, key, optimizer):
    from ase_granular import GranularCalculator
    base = load(args.data, "jammed_p1e-3")
    current = []

    def fresh(i):
        atoms = base.copy()
        atoms.calc = GranularCalculator()
        current[:] = [atoms]

    warm_small(args, lambda atoms: aqs(atoms, optimizer, 3))
    batches = timed_batches(lambda: aqs(current[0], optimizer), 1, 2 if args.quick else 3,
                            timed_seconds(args), fresh)
    return figures(key, batches, 1.0)


def worker_aqs_fire(args):
    """Case 8a: 20 AQS steps with the package FIRE (the default), s."""
    return aqs_case(args, "aqs_fire_s", None)


def worker_aqs_newton(args):
    """Case 8b: 20 AQS steps with Newton (its shear predictor), s."""
    return aqs_case(args, "aqs_newton_s", newton_class())


def the_sweep(tasks=SWEEP_TASKS):
    return sweep_module().Sweep("shear", {"seed": list(range(tasks))}, {"n": SWEEP_N})


def run_sweep_once(tasks=SWEEP_TASKS):
    """Run the shear sweep serially in a fresh folder; its records, the packings as hashes
    (their paths are the folder's)."""
    with tempfile.TemporaryDirectory(prefix="sweep-") as folder:
        records = sweep_module().run_sweep(the_sweep(tasks), folder, client="serial",
                                           progress=False)
        for record in records:
            if isinstance(record.get("packing"), str):
                path = Path(record["packing"])
                record["packing"] = {"file": str(path.relative_to(folder)),
                                     "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    return records


def worker_sweep(args):
    """Case 9: a 16-task serial shear sweep at n = 64, s."""
    failed = []

    def run():
        failed.extend(r for r in run_sweep_once() if r.get("status") != "ok")

    run_sweep_once(1)
    batches = timed_batches(run, 1, 2 if args.quick else 3, timed_seconds(args))
    if failed:
        sys.exit(f"sweep tasks failed: {failed[0]}")
    return figures("sweep_s", batches, 1.0)


# ------------------------------------------------------------------ same answers
def plain(value):
    """``value`` as JSON (arrays to lists, numpy scalars to Python ones; floats exact)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def without_time(value):
    """``value`` with every key that names a time (``seconds``, ...) removed, at any depth."""
    if isinstance(value, dict):
        return {k: without_time(v) for k, v in value.items()
                if not any(t in str(k).lower() for t in TIME_KEYS)}
    if isinstance(value, list):
        return [without_time(v) for v in value]
    return value


def elastic_fields(moduli):
    """Every field and public property of an ``ElasticConstants``, by name."""
    names = [f.name for f in dataclasses.fields(moduli)] if dataclasses.is_dataclass(moduli) \
        else []
    names += [n for n, v in vars(type(moduli)).items()
              if isinstance(v, property) and not n.startswith("_") and n not in names]
    return {n: plain(getattr(moduli, n)) for n in names}


def worker_answers(args):
    """The figures that must not change: AQS curves, moduli, sweep records."""
    from ase_granular import GranularCalculator, elastic_constants
    out = {"aqs": {}}
    for name, optimizer in (("fire", None), ("newton", newton_class())):
        atoms = load(args.data, "jammed_p1e-3")
        atoms.calc = GranularCalculator()
        out["aqs"][name] = plain(aqs(atoms, optimizer))
    out["elastic"] = elastic_fields(elastic_constants(load(args.data, "jammed_p1e-3")))
    out["sweep"] = plain(without_time(run_sweep_once()))
    return out


WORKERS = {"prepare": worker_prepare, "warm": worker_warm, "forces": worker_forces,
           "fire": worker_fire, "hessian": worker_hessian, "rebuild": worker_rebuild,
           "elastic": worker_elastic, "newton": worker_newton, "aqs_fire": worker_aqs_fire,
           "aqs_newton": worker_aqs_newton, "sweep": worker_sweep, "answers": worker_answers}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", choices=sorted(WORKERS))
    p.add_argument("--tree", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    module = import_checked(args.tree, announce=args.case == "warm")
    result = WORKERS[args.case](args)
    result["module"] = module
    result["api"] = api_paths()
    print(json.dumps(result))


if __name__ == "__main__":
    main()

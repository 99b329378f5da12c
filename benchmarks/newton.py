"""Newton on the exact Hessian against the compiled FIRE, one run.

    python -m benchmarks newton                  # all cases, 5 repeats
    python -m benchmarks newton --quick          # N = 1024 only, 3 repeats, 20 AQS steps
    python -m benchmarks newton --smoke          # every path once at N = 128 (CI)
    python -m benchmarks newton --json newton.json --repeats 7 --aqs-steps 50

Cases, every relaxation to max|F_i| < 1e-12 as ``atoms.get_forces()``
measures it, both optimisers from copies of the same state, interleaved
(Newton, FIRE, Newton, FIRE, ...) so that the shared machine's load falls on
both alike:

1. ``aqs1024``: a jammed packing (``random_packing(1024, 0.84, seed=7)``,
   ``jam(atoms, 1e-3)``, then FIRE to 1e-12, as the peer workflows' config)
   after one simple-shear step of 1e-4 (``ase_granular.shear.apply_shear``).
   Newton from the affine state, Newton from the linear-response prediction
   (``Newton.shear_predictor``: affine + non-affine response; its solve is
   inside the timed region), and FIRE from the affine state.
2. ``aqs4096``: the same at N = 4096.
3. ``random1024``: ``random_packing(1024, 0.88, seed=20251101)`` (the peer
   workflows' start) relaxed by FIRE to max|F| < 1e-4 (untimed), then each
   optimiser to 1e-12.
4. ``aqs1024_p1e-05``, ``aqs1024_p1e-06``: case 1 for packings jammed at
   p = 1e-5 and 1e-6 (``seed=3``), with a strain step of ``0.1 p`` (1e-4 at
   p = 1e-3): nearer jamming, where FIRE's steps grow as the packing softens.
5. ``chain``: quasistatic shear, ``--aqs-steps`` steps of 1e-4 from the
   N = 1024 jammed packing: Newton with the predictor against FIRE, each a
   chain of its own (after a step where the two land in different minima
   the chains differ); per step: wall time, force evaluations, factorisations;
   5b the same near jamming: the packing at p = 1e-5, steps of 1e-6.

6. ``jam``: ``jam(atoms, p)`` from ``random_packing(N, 0.84, seed)`` with the
   package FIRE (the default) and with ``optimizer=Newton``, for several
   seeds (N = 1024 at p = 1e-7; N = 4096 at p = 1e-6 unless ``--quick``):
   wall time per seed, and the mean and standard error of phi_J and Z of
   each method over the seeds.
7. ``floor``: the smallest max|F| each optimiser reaches (``fmax = 0``,
   Newton 30 iterations, FIRE 30,000 steps) from the jammed N = 1024
   packings at p = 1e-3, 1e-5 and 1e-7, against the precision floor of
   ``docs/theory.md`` ("The precision floor"): an overlap carries ``eps L`` of rounding, so a
   contact force ``phi'(delta)`` about ``eps L phi''``, and a disc's sum of
   about four of them twice that.
8. ``pressure``: Newton at fixed 2D pressure against the package FIRE at
   fixed pressure from the same start (FIRE's fixed-pressure minimum of the
   N = 1024 packing at p = 1e-3, compressed by 1e-4), to max|F| < 1e-12
   and the cell's residual as FIRE defines it.

Reported: wall time (median over the repeats, with the range), force
evaluations (FIRE: its steps + 1 a run, as the peer workflows count;
Newton: its ``n_force_calls``, FIRE fallbacks included), Hessian assemblies,
factorisations, triangular solves, FIRE steps inside Newton, the final
max|F| and the energy against FIRE's minimum.  Numba compilation is done
before any timing.  Nothing asserts on a time.
"""
import statistics
import time

import numpy as np

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import contact_network, packing_fraction, shear_stress
from ase_granular.cell import apply_shear
from ase_granular.contact import stiffness_array
from ase_granular.optimize import FIRE, Newton, fire_parameters

from .study import Study
from .systems import FMAX, copy_of, jammed, largest_force, prerelaxed_random

STRAIN_STEP = 1e-4


# ------------------------------------------------------------------ one relaxation
def run_fire(atoms):
    opt = FIRE(atoms, logfile=None, **fire_parameters(atoms))
    t0 = time.perf_counter()
    ok = opt.run(fmax=FMAX, steps=10**7)
    wall = time.perf_counter() - t0
    return wall, {"converged": bool(ok), "force_calls": int(opt.nsteps) + 1,
                  "steps": int(opt.nsteps)}


def run_newton(atoms, predictor=None):
    """Newton to FMAX; ``predictor = (strain, reference cell)``: the increment is applied by
    ``shear_predictor`` inside the timed region (the atoms are then the unstrained state)."""
    opt = Newton(atoms, logfile=None)
    t0 = time.perf_counter()
    if predictor is not None:
        opt.shear_predictor(*predictor)
    ok = opt.run(fmax=FMAX, steps=10_000)
    wall = time.perf_counter() - t0
    return wall, newton_counts(opt, ok)


def newton_counts(opt, ok=True):
    return {"converged": bool(ok), "force_calls": opt.n_force_calls,
            "hessians": opt.n_hessian_calls, "factorisations": opt.n_factorisations,
            "solves": opt.n_solves, "newton_steps": opt.n_newton_steps,
            "fallback_fire_steps": opt.n_fallback_steps, "steps": int(opt.nsteps)}


def compare(cases, start_of, repeats):
    """Interleaved repeats of ``cases`` (name -> callable(atoms) -> (wall, counts)), each
    from ``start_of(name)`` (a fresh copy); returns the summaries and the final states."""
    walls = {name: [] for name in cases}
    counts, finals = {}, {}
    for _ in range(repeats):
        for name, run in cases.items():
            atoms = start_of(name)
            wall, c = run(atoms)
            walls[name].append(wall)
            counts[name] = c
            finals[name] = atoms
    out = {}
    reference = finals["fire"]
    e_ref = reference.get_potential_energy()
    for name in cases:
        w = walls[name]
        atoms = finals[name]
        out[name] = dict(counts[name], wall_median_s=statistics.median(w), wall_min_s=min(w),
                         wall_max_s=max(w), walls_s=w, final_max_force=largest_force(atoms),
                         energy_vs_fire=float((atoms.get_potential_energy() - e_ref) / e_ref))
    return out


def aqs_case(base, repeats, strain=STRAIN_STEP):
    reference = base.cell.array.copy()

    def strained():
        atoms = copy_of(base)
        apply_shear(atoms, strain, reference)
        return atoms

    cases = {"newton": run_newton,
             "newton+predictor": lambda atoms: run_newton(atoms, (strain, reference)),
             "fire": run_fire}
    return compare(cases, lambda name: copy_of(base) if name == "newton+predictor"
                   else strained(), repeats)


def random_case(base, repeats):
    return compare({"newton": run_newton, "fire": run_fire}, lambda name: copy_of(base),
                   repeats)


# ------------------------------------------------------------------ AQS chains
def chain(base, steps, strain_step=STRAIN_STEP, fmax=FMAX):
    """``steps`` AQS steps with Newton + predictor and with FIRE, each its own chain, every
    relaxation to ``fmax``."""
    reference = base.cell.array.copy()
    out = {}
    for method in ("newton+predictor", "fire"):
        atoms = copy_of(base)
        opt = Newton(atoms, logfile=None) if method != "fire" else None
        walls, calls, facts, taus = [], [], [], []
        for step in range(1, steps + 1):
            strain = step * strain_step
            t0 = time.perf_counter()
            if opt is not None:
                before = (opt.n_force_calls, opt.n_factorisations)
                opt.shear_predictor(strain, reference)
                assert opt.run(fmax=fmax, steps=10_000)
                calls.append(opt.n_force_calls - before[0])
                facts.append(opt.n_factorisations - before[1])
            else:
                apply_shear(atoms, strain, reference)
                f = FIRE(atoms, logfile=None, **fire_parameters(atoms))
                assert f.run(fmax=fmax, steps=10**7)
                calls.append(int(f.nsteps) + 1)
                facts.append(0)
            walls.append(time.perf_counter() - t0)
            taus.append(shear_stress(atoms))
        out[method] = {"wall_s": float(sum(walls)), "walls_s": walls, "force_calls": calls,
                       "factorisations": facts, "tau": taus,
                       "max_force_final": largest_force(atoms)}
    tau_n, tau_f = (np.array(out[m]["tau"]) for m in ("newton+predictor", "fire"))
    increments = np.diff(np.r_[shear_stress(base), tau_f])
    typical = float(np.median(np.abs(increments)))     # ~ G d(gamma), an elastic step
    same = np.abs(tau_n - tau_f) < 3e-4 * typical      # ~1e-9 at p = 1e-3
    out["same_branch_steps"] = int(same.sum())
    out["first_step_off_branch"] = int(np.argmin(same)) + 1 if not same.all() else None
    drops = np.flatnonzero(increments < -0.04 * typical) + 1   # 1e-7 at p = 1e-3
    out["fire_stress_drops_at"] = drops.tolist()
    return out


# ------------------------------------------------------------------ jam, floor, pressure
def jam_case(n, pressure, seeds):
    """``jam`` with FIRE and with Newton, interleaved, over ``seeds``."""
    out = {"fire": [], "newton": []}
    for seed in seeds:
        for method in ("newton", "fire"):
            atoms = random_packing(n, 0.84, seed=seed)
            atoms.calc = GranularCalculator()
            t0 = time.perf_counter()
            result = jam(atoms, pressure, optimizer=Newton if method == "newton" else None)
            out[method].append({"seed": seed, "wall_s": time.perf_counter() - t0,
                                "phi": result["phi"], "Z": result["Z_stable"],
                                "iterations": result["iterations"]})
    for method in ("fire", "newton"):
        runs = out[method]
        out[method + "_summary"] = {
            key: (float(np.mean([r[key] for r in runs])),
                  float(np.std([r[key] for r in runs], ddof=1) / np.sqrt(len(runs)))
                  if len(runs) > 1 else float("nan"))
            for key in ("phi", "Z", "wall_s")}
    return out


def jam_table(title, result):
    lines = [f"### {title}", "", "| method | wall s per seed (runs) | phi_J (mean ± s.e.) | "
             "Z_stable (mean ± s.e.) | FIRE time / this |", "|---|---|---|---|---:|"]
    fire_wall = result["fire_summary"]["wall_s"][0]
    for method in ("newton", "fire"):
        s = result[method + "_summary"]
        runs = ", ".join(f"{r['wall_s']:.2f}" for r in result[method])
        lines.append(f"| {method} | {s['wall_s'][0]:.2f} ({runs}) | {s['phi'][0]:.5f} ± "
                     f"{s['phi'][1]:.5f} | {s['Z'][0]:.4f} ± {s['Z'][1]:.4f} | "
                     f"{fire_wall / s['wall_s'][0]:.2f} |")
    return "\n".join(lines)


def floor_case(pressure, n=1024):
    """Smallest max|F| reached by Newton (30 iterations) and FIRE (30,000 steps)."""
    base = jammed(n, seed=3, pressure=pressure)
    eps = np.finfo(float).eps
    length = float(np.sqrt(abs(np.linalg.det(base.cell.array[:2, :2]))))
    pairs = base.calc.pair_view(base)
    network = contact_network(base)
    stiffness = float(np.median(stiffness_array(network.overlap, pairs.k, pairs.alpha)))
    predicted = 2.0 * eps * length * stiffness
    out = {"pressure": pressure, "L": length, "median_stiffness": stiffness,
           "predicted_floor": predicted}
    for method in ("newton", "fire"):
        atoms = copy_of(base)
        seen = []
        if method == "newton":
            opt = Newton(atoms, logfile=None)
            opt.attach(lambda: seen.append(largest_force(atoms)))
            opt.run(fmax=0.0, steps=30)
        else:
            opt = FIRE(atoms, logfile=None, **fire_parameters(atoms))
            opt.attach(lambda: seen.append(largest_force(atoms)), interval=100)
            opt.run(fmax=0.0, steps=30_000)
        seen.append(largest_force(atoms))
        out[method] = float(min(seen))
    return out


def floor_table(results, n=1024):
    lines = [f"### 7. The force floor (N = {n}): smallest max|F| reached", "",
             "| p | L | predicted 2 eps L phi'' | Newton | FIRE |", "|---|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r['pressure']:g} | {r['L']:.1f} | {r['predicted_floor']:.1e} | "
                     f"{r['newton']:.1e} | {r['fire']:.1e} |")
    return "\n".join(lines)


def pressure_case(base, repeats):
    """Fixed-pressure Newton against fixed-pressure FIRE from FIRE's fixed-pressure
    minimum compressed by 1e-4."""
    p = 1e-3
    start = copy_of(base)
    assert FIRE(start, logfile=None, pressure=p,
                **fire_parameters(start)).run(fmax=FMAX, steps=10**7)    # untimed
    cell = start.cell.array.copy()
    cell[:2, :2] *= 1.0 - 1e-4
    start.set_cell(cell, scale_atoms=True)

    def run(method):
        def go(atoms):
            t0 = time.perf_counter()
            if method == "newton":
                opt = Newton(atoms, logfile=None, pressure=p)
                ok = opt.run(fmax=FMAX, steps=10_000)
                counts = dict(newton_counts(opt, ok), cell_steps=opt.n_cell_steps)
            else:
                opt = FIRE(atoms, logfile=None, pressure=p, **fire_parameters(atoms))
                ok = opt.run(fmax=FMAX, steps=10**7)
                counts = {"converged": bool(ok), "force_calls": int(opt.nsteps) + 1,
                          "steps": int(opt.nsteps)}
            wall = time.perf_counter() - t0
            counts["phi"] = float(packing_fraction(atoms))
            return wall, counts
        return go

    return compare({"newton": run("newton"), "fire": run("fire")},
                   lambda name: copy_of(start), repeats)


# ------------------------------------------------------------------ report
def table(title, results):
    lines = [f"### {title}", "",
             "| method | wall s (median) | range (s) | force evals | Hessians | "
             "factorisations | solves | FIRE steps in it | final max abs(F_i) | "
             "(E - E_FIRE) / E_FIRE | FIRE wall / this |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    fire_wall = results["fire"]["wall_median_s"]
    for name, r in results.items():
        lines.append(
            f"| {name} | {r['wall_median_s']:.4f} | {r['wall_min_s']:.4f}-{r['wall_max_s']:.4f}"
            f" | {r['force_calls']:,} | {r.get('hessians', 0)} | {r.get('factorisations', 0)}"
            f" | {r.get('solves', 0)} | {r.get('fallback_fire_steps', r['steps'])} | "
            f"{r['final_max_force']:.2e} | {r['energy_vs_fire']:.1e} | "
            f"{fire_wall / r['wall_median_s']:.2f} |")
    return "\n".join(lines)


def chain_table(result, steps, strain_step=STRAIN_STEP, n=1024, pressure=1e-3):
    lines = [f"### AQS chain, N = {n} at p = {pressure:g}, {steps} steps of {strain_step:g}",
             "",
             "| method | wall s | ms per step (median) | force evals per step (median, mean) | "
             "factorisations per step (mean) | final max abs(F_i) |",
             "|---|---:|---:|---:|---:|---:|"]
    for name in ("newton+predictor", "fire"):
        r = result[name]
        lines.append(f"| {name} | {r['wall_s']:.3f} | {1e3 * statistics.median(r['walls_s']):.1f}"
                     f" | {statistics.median(r['force_calls']):.0f}, "
                     f"{statistics.mean(r['force_calls']):.0f} | "
                     f"{statistics.mean(r['factorisations']):.2f} | "
                     f"{r['max_force_final']:.2e} |")
    lines.append("")
    lines.append(f"Same branch (abs(delta tau) < 3e-4 of an elastic step): "
                 f"{result['same_branch_steps']} / {steps} steps; first step off: {result['first_step_off_branch']}; FIRE's stress "
                 f"drops (> 4 % of an elastic step) at steps "
                 f"{result['fire_stress_drops_at']}.")
    return "\n".join(lines)


def warm_up():
    """Compile every numba path of both optimisers on a small system (not timed)."""
    base = jammed(64, seed=1)
    reference = base.cell.array.copy()
    atoms = copy_of(base)
    opt = Newton(atoms, logfile=None)
    opt.shear_predictor(STRAIN_STEP, reference)
    opt.run(fmax=FMAX, steps=100)
    atoms = copy_of(base)
    apply_shear(atoms, STRAIN_STEP, reference)
    Newton(atoms, logfile=None).run(fmax=FMAX, steps=100)
    atoms = random_packing(64, 0.9, seed=1)
    atoms.calc = GranularCalculator()
    Newton(atoms, logfile=None).run(fmax=FMAX, steps=100)


def measure(mode="full", repeats=None, steps=None, jam_seeds=None, emit=print):
    """Run the cases; ``mode`` is ``"full"``, ``"quick"`` (N = 1024 only) or ``"smoke"``
    (every path once at N = 128, figures meaningless).  Returns the results (a dict);
    ``emit`` receives each table as it is made."""
    smoke, quick = mode == "smoke", mode in ("quick", "smoke")
    n = 128 if smoke else 1024
    repeats = repeats or (1 if smoke else 3 if quick else 5)
    steps = steps or (2 if smoke else 20 if quick else 50)
    jam_seeds = list(range(jam_seeds or (1 if smoke else 3 if quick else 10)))
    out = {"mode": mode, "repeats": repeats, "n": n}
    t_start = time.perf_counter()
    warm_up()
    emit(f"# Newton vs FIRE (max|F_i| < {FMAX:g}), {repeats} interleaved repeats, N = {n}\n")
    base = jammed(n)
    out["aqs1024"] = aqs_case(base, repeats)
    emit(table(f"1. One AQS step (1e-4) of the N = {n} packing at p = 1e-3", out["aqs1024"]))
    if not quick:
        out["aqs4096"] = aqs_case(jammed(4096), repeats)
        emit(table("2. One AQS step (1e-4) of an N = 4096 packing at p = 1e-3",
                   out["aqs4096"]))
    out["random1024"] = random_case(prerelaxed_random(n), repeats)
    emit(table(f"3. Random packing, phi = 0.88, N = {n}, FIRE-prerelaxed to 1e-4",
               out["random1024"]))
    for pressure in (1e-5,) if smoke else (1e-5, 1e-6):
        key = f"aqs1024_p{pressure:.0e}"
        out[key] = aqs_case(jammed(n, seed=3, pressure=pressure), repeats, 0.1 * pressure)
        emit(table(f"4. One AQS step ({0.1 * pressure:g}) of an N = {n} packing at "
                   f"p = {pressure:g}", out[key]))
    out["chain"] = chain(base, steps)
    emit("### 5. " + chain_table(out["chain"], steps, n=n)[4:])
    low = jammed(n, seed=3, pressure=1e-5)
    out["chain_p1e-05"] = chain(low, steps, 1e-6)
    emit("### 5b. " + chain_table(out["chain_p1e-05"], steps, 1e-6, n, 1e-5)[4:])
    out["jam1024"] = jam_case(n, 1e-5 if smoke else 1e-7, jam_seeds)
    emit(jam_table(f"6a. jam(atoms, {1e-5 if smoke else 1e-7:g}), N = {n}, "
                   f"{len(jam_seeds)} seeds", out["jam1024"]))
    if not quick:
        seeds4096 = jam_seeds[:max(2, len(jam_seeds) // 3)]
        out["jam4096"] = jam_case(4096, 1e-6, seeds4096)
        emit(jam_table(f"6b. jam(atoms, 1e-6), N = 4096, {len(seeds4096)} seeds",
                       out["jam4096"]))
    out["floor"] = [floor_case(p, n) for p in ((1e-3,) if smoke else (1e-3, 1e-5, 1e-7))]
    emit(floor_table(out["floor"], n))
    out["pressure"] = pressure_case(base, repeats)
    emit(table(f"8. Fixed pressure p = 1e-3, N = {n}, from the minimum compressed by 1e-4",
               out["pressure"]))
    out["total_s"] = time.perf_counter() - t_start
    emit(f"(total {out['total_s']:.0f} s)")
    return out


class NewtonStudy(Study):
    """The cases above (see the module docstring)."""

    has_quick = True

    @classmethod
    def arguments(cls, p):
        p.add_argument("--repeats", type=int, default=None)
        p.add_argument("--aqs-steps", type=int, default=None)
        p.add_argument("--jam-seeds", type=int, default=None,
                       help="seeds of the jam comparison (default 3 quick, 10 full)")

    def run(self):
        o = self.options
        tables = []

        def emit(text):
            tables.append(text)
            self.log(text)
        out = measure(o.mode, o.repeats, o.aqs_steps, o.jam_seeds, emit=emit)
        out["tables"] = tables
        return out

    def report(self, results):
        return "\n\n".join(results["tables"])


STUDY = NewtonStudy

"""One packing on every core: the threaded kernels and FIRE against one thread, side by side.

    python -m benchmarks threads                    # N = 1024 .. 2^20, FIRE at 65536
    python -m benchmarks threads --quick            # N <= 65536, FIRE at 16384
    python -m benchmarks threads --smoke            # every path once at N = 256
    python -m benchmarks threads --only none --scale 65536    # the scale run alone
    python -m benchmarks threads --only none --scale-from ck.extxyz --scale-trace 3000000

Every row times the same work with 1 and with 2 threads (``threads(n,
min_discs=0)``: the threaded path even where the package would stay serial),
interleaved round after round in one process (:mod:`benchmarks.timing`), and
with the package's own choice (``threads(2)``: serial below ``MIN_DISCS``):

- ``percall``: energy, forces and stress through the calculator after a move
  of about 1e-4 diameters (the list reused: the cached call), on the peers'
  random packing (:func:`benchmarks.systems.packing`); per disc and the ratio;
- ``fire steps``: FIRE steps at fixed cell on a relaxed packing (a relaxed
  16384 tiled, so every N has the same local structure), moved by 1e-6
  diameters so that no step rebuilds the list: the steps alone;
- ``fire from random``: FIRE from the random start (phi = 0.88) to
  max|F_i| < 1e-8, time to the result, with the list builds counted and
  timed (matscipy's build holds the GIL and runs on one core); ``--random-skins``
  repeats it at other skins (mean diameters): a larger skin builds less often;
- ``hessian``: the Hessian assembly (``hessian_matrix``) on the relaxed packing;
- ``--scale N``: one packing jammed at ``--scale-pressure`` (1e-5) from
  ``random_packing(N, 0.84, seed=7)``, then ``--scale-steps`` (20) AQS steps
  of ``--scale-strain-step`` (1e-4), on 2 threads: seconds, force
  evaluations, list builds and the process's peak memory (``ru_maxrss``)
  per stage.  ``--scale-checkpoint FILE`` writes the packing after every
  step (and the jammed one to ``FILE`` with ``-jam`` added to its stem),
  ``--scale-from FILE`` goes on from such a file
  (instead of ``--scale N``), ``--scale-cap STEPS`` bounds each relaxation,
  ``--scale-optimizer newton`` shears with Newton, and ``--scale-trace
  STEPS`` relaxes one increment from ``--scale-from`` as the workflow does,
  logging max|F|, the energy and the contacts every 50,000 steps (an
  avalanche still going down, or a stall).

A control runs in the same rounds: a compute-bound loop (``np.sin`` summed)
on 1 and 2 threads, whose ratio is what this shared machine gave two threads
at the time (2.0 when both cores are free; less when another tenant holds
one).  A row's ratio means little when the control's is well below 2.
"""
import time

import numba
import numpy as np

from ase_granular import GranularCalculator, random_packing, threads
from ase_granular.hessian import hessian_matrix
from ase_granular.optimize import FIRE, fire_parameters

from . import timing
from .study import Study
from .systems import packing, positions_frames, warm_up

FULL_SIZES = (1024, 4096, 16384, 65536, 262144, 1048576)
QUICK_SIZES = (1024, 4096, 16384, 65536)


@numba.njit(parallel=True, cache=True)
def _control(a, chunks):
    part = np.zeros(chunks)
    n = a.shape[0]
    for t in numba.prange(chunks):
        acc = 0.0
        for q in range(t * n // chunks, (t + 1) * n // chunks):
            acc += np.sin(a[q])
        part[t] = acc
    return part.sum()


def _with(n_threads, min_discs, run):
    def call():
        with threads.threads(n_threads, min_discs=min_discs):
            run()
    return call


def control_case(key, n_threads):
    a = np.random.default_rng(0).random(200_000)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return timing.Case(key, lambda: _control(a, n_threads))


def percall(n, rounds, batch_s):
    atoms = packing(n, seed=1)
    atoms.calc = GranularCalculator()
    frames = positions_frames(atoms)
    target = atoms.arrays["positions"]
    wanted = ["energy", "forces", "stress"]

    def run():
        atoms.calc.calculate(atoms, wanted)

    def prepare(i):
        target[...] = frames[i % 2]

    cases = [timing.Case("1 thread", _with(1, 0, run), prepare),
             timing.Case("2 threads", _with(2, 0, run), prepare),
             timing.Case("package", _with(2, None, run), prepare),
             control_case("control 1", 1), control_case("control 2", 2)]
    out = timing.interleaved(cases, rounds, batch_s)
    out["n"] = n
    out["pairs"] = int(atoms.calc.neighbour_list.n_pairs)
    return out


def _relaxed(n_tile):
    """A relaxed packing of ``n_tile`` discs (FIRE to 1e-10 from phi = 0.86)."""
    atoms = random_packing(n_tile, 0.86, seed=3)
    atoms.calc = GranularCalculator()
    FIRE(atoms, logfile=None, **fire_parameters(atoms)).run(fmax=1e-10, steps=10 ** 6)
    return atoms


def tiled(base, n):
    """``base`` repeated ``m x m`` times to ``n`` discs (``n / len(base)`` a square)."""
    m = int(round(np.sqrt(n / len(base))))
    if m * m * len(base) != n:
        raise ValueError(f"{n} is not a square multiple of {len(base)}")
    return base.repeat((m, m, 1))


def fire_steps(base, n, rounds, steps):
    atoms = _at_size(base, n)
    rng = np.random.default_rng(1)
    start = atoms.positions.copy()
    start[:, :2] += rng.normal(scale=1e-6, size=(n, 2))
    params = fire_parameters(base)
    builds = {}

    def block(key, n_threads):
        def run():
            atoms.positions = start
            atoms.calc = GranularCalculator()
            with threads.threads(n_threads, min_discs=0):
                atoms.get_forces()
                opt = FIRE(atoms, logfile=None, **params)
                t0 = time.perf_counter()
                opt.run(fmax=1e-14, steps=steps)
                seconds = time.perf_counter() - t0
            builds[key] = atoms.calc.neighbour_list.builds
            return seconds, steps
        return run

    def control(n_threads):
        a = np.random.default_rng(0).random(2_000_000)

        def run():
            t0 = time.perf_counter()
            _control(a, n_threads)
            return time.perf_counter() - t0, 1
        return run

    out = timing.interleaved_blocks({"1 thread": block("1 thread", 1),
                                     "2 threads": block("2 threads", 2),
                                     "control 1": control(1), "control 2": control(2)}, rounds)
    out["n"], out["steps"], out["builds"] = n, steps, builds
    return out


def fire_from_random(n, fmax, skin=None):
    """FIRE from random on 1 and 2 threads; ``skin`` in mean diameters (None: the default)."""
    out = {"n": n, "fmax": fmax, "skin": skin}
    for key, n_threads in (("1 thread", 1), ("2 threads", 2)):
        atoms = random_packing(n, 0.88, seed=20251101)
        diameter = 2.0 * float(np.mean(GranularCalculator().disc_radii(atoms)))
        atoms.calc = calc = GranularCalculator() if skin is None else \
            GranularCalculator(skin=skin * diameter)
        with threads.threads(n_threads, min_discs=0):
            opt = FIRE(atoms, logfile=None, **fire_parameters(atoms))
            t0 = time.perf_counter()
            converged = opt.run(fmax=fmax, steps=10 ** 7)
            seconds = time.perf_counter() - t0
        nl = calc.neighbour_list
        # what one build costs here, timed after the run on the final positions
        snap = np.empty_like(atoms.positions)
        build_s = np.inf
        for _ in range(2):
            t1 = time.perf_counter()
            nl.rebuild(atoms.positions, atoms.cell.array[:2, :2], snap)
            build_s = min(build_s, time.perf_counter() - t1)
        nl.builds -= 2
        out[key] = {"seconds": seconds, "steps": int(opt.nsteps), "builds": int(nl.builds),
                    "build_s": build_s, "converged": bool(converged)}
    return out


def _at_size(base, n):
    atoms = tiled(base, n) if n != len(base) else base.copy()
    atoms.calc = GranularCalculator()
    return atoms


def hessian(base, n, rounds, batch_s):
    atoms = _at_size(base, n)
    atoms.get_forces()
    cases = [timing.Case("1 thread", _with(1, 0, lambda: hessian_matrix(atoms.calc, atoms))),
             timing.Case("2 threads", _with(2, 0, lambda: hessian_matrix(atoms.calc, atoms))),
             control_case("control 1", 1), control_case("control 2", 2)]
    out = timing.interleaved(cases, rounds, batch_s)
    out["n"] = n
    return out


def _control_ratio(entry):
    if "control 1" not in entry:
        return "-"
    return f"{entry['control 1']['median_s'] / entry['control 2']['median_s']:.2f}"


class Threads(Study):
    has_quick = True

    @classmethod
    def arguments(cls, p):
        p.add_argument("--sizes", default=None, help="comma list of N for the per-call rows")
        p.add_argument("--rounds", type=int, default=7, help="interleaved rounds")
        p.add_argument("--batch-s", type=float, default=0.1, help="seconds per batch")
        p.add_argument("--fire-steps", type=int, default=300, help="FIRE steps per block")
        p.add_argument("--step-sizes", default=None, help="N of the FIRE-step and Hessian rows")
        p.add_argument("--random-sizes", default=None, help="N of the FIRE-from-random rows")
        p.add_argument("--random-skins", default=None,
                       help="comma list of skins (mean diameters) of the FIRE-from-random "
                            "rows (default: the package's, 0.2)")
        p.add_argument("--scale", type=int, default=0, metavar="N",
                       help="also the scale run: jam N discs at --scale-pressure, then "
                            "--scale-steps AQS steps, on 2 threads (0: no)")
        p.add_argument("--scale-pressure", type=float, default=1e-5)
        p.add_argument("--scale-steps", type=int, default=20)
        p.add_argument("--scale-strain-step", type=float, default=1e-4,
                       help="the scale run's AQS increment")
        p.add_argument("--scale-checkpoint", default=None, metavar="FILE",
                       help="write the scale run's packing here after each step (and the "
                            "jammed one with -jam added to the stem)")
        p.add_argument("--scale-from", default=None, metavar="FILE",
                       help="go on from such a checkpoint instead of jamming")
        p.add_argument("--scale-optimizer", default="fire", choices=("fire", "newton"),
                       help="the AQS steps' optimiser")
        p.add_argument("--scale-cap", type=int, default=1_000_000, metavar="STEPS",
                       help="most optimiser steps per AQS relaxation (the workflow's "
                            "default: 1e6)")
        p.add_argument("--scale-trace", type=int, default=0, metavar="STEPS",
                       help="instead of the AQS steps: one increment from "
                            "--scale-from, relaxed by FIRE for at most STEPS steps, with "
                            "max|F| logged every 50,000 steps (0: no)")
        p.add_argument("--only", default="percall,fire_steps,fire_from_random,hessian",
                       help="comma list of the sections to run")

    @classmethod
    def smoke(cls, o):
        o.sizes, o.step_sizes, o.random_sizes = "256", "256", "256"
        o.rounds, o.batch_s, o.fire_steps = 1, 0.01, 5
        o.scale, o.scale_pressure, o.scale_steps = 256, 1e-3, 2

    def setup(self):
        o = self.options
        if o.scale_trace and not o.scale_from:
            raise ValueError("--scale-trace relaxes an increment from a checkpoint: give "
                             "--scale-from FILE too")
        warm_up()
        quick = o.mode == "quick"
        self.sizes = [int(s) for s in o.sizes.split(",")] if o.sizes else \
            list(QUICK_SIZES if quick else FULL_SIZES)
        self.step_sizes = [int(s) for s in o.step_sizes.split(",")] if o.step_sizes else \
            ([16384, 65536] if quick else [16384, 65536, 262144])
        self.random_sizes = [int(s) for s in o.random_sizes.split(",")] if o.random_sizes \
            else ([16384] if quick else [65536])
        self.base = _relaxed(min(self.step_sizes))
        for n_threads in (1, 2):      # every threaded path compiled before any clock
            with threads.threads(n_threads, min_discs=0):
                a = self.base.copy()
                a.calc = GranularCalculator()
                a.get_stress()
                hessian_matrix(a.calc, a)
                FIRE(a, logfile=None).run(fmax=1e-3, steps=3)
                FIRE(a, logfile=None, pressure=1e-3).run(fmax=1e-3, steps=3)

    def run(self):
        o = self.options
        only = set(o.only.split(","))
        out = {"percall": [], "fire_steps": [], "fire_from_random": [], "hessian": [],
               "min_discs": threads.MIN_DISCS, "scale": None}
        for n in self.sizes if "percall" in only else ():
            self.log(f"percall N = {n}")
            out["percall"].append(percall(n, o.rounds, o.batch_s))
        for n in self.step_sizes:
            if "fire_steps" in only:
                self.log(f"FIRE steps N = {n}")
                out["fire_steps"].append(fire_steps(self.base, n, max(2, o.rounds // 2),
                                                    o.fire_steps))
            if "hessian" in only:
                self.log(f"Hessian N = {n}")
                out["hessian"].append(hessian(self.base, n, o.rounds, o.batch_s))
        for n in self.random_sizes if "fire_from_random" in only else ():
            self.log(f"FIRE from random N = {n}")
            skins = [float(x) for x in o.random_skins.split(",")] if o.random_skins \
                else [None]
            for skin in skins:
                out["fire_from_random"].append(fire_from_random(n, 1e-8, skin))
        if o.scale or o.scale_from:
            if o.scale_trace:
                out["scale_trace"] = trace_increment(o.scale_from, o.scale_trace, 2, self.log,
                                                     o.scale_strain_step)
            else:
                out["scale"] = scale_run(o.scale, o.scale_pressure, o.scale_steps, 2,
                                         self.log, o.scale_checkpoint, o.scale_from,
                                         o.scale_optimizer, o.scale_cap,
                                         o.scale_strain_step)
        return out

    def report(self, r):
        def ms(entry, key):
            return entry[key]["median_s"]

        lines = ["Energy, forces and stress through the calculator, the list reused "
                 "(median over interleaved calls; ratio = 1 thread / 2 threads; 'package': "
                 f"2 threads, serial below {r['min_discs']} discs; control: the machine's "
                 "2-thread ratio on a compute-bound loop in the same rounds):", "",
                 "| N | 1 thread, us | ns/disc | 2 threads, us | ns/disc | ratio | package, us "
                 "| control |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for e in r["percall"]:
            n = e["n"]
            a, b, c = ms(e, "1 thread"), ms(e, "2 threads"), ms(e, "package")
            ctl = ms(e, "control 1") / ms(e, "control 2")
            lines.append(f"| {n} | {a * 1e6:.0f} | {a * 1e9 / n:.1f} | {b * 1e6:.0f} | "
                         f"{b * 1e9 / n:.1f} | {a / b:.2f} | {c * 1e6:.0f} | {ctl:.2f} |")
        by_n = {e["n"]: e for e in r["percall"]}
        if 16384 in by_n and max(by_n) > 16384:
            big = max(by_n)
            for key in ("1 thread", "2 threads"):
                per = [ms(by_n[m], key) / m for m in (16384, big)]
                lines.append(f"\nPer disc at N = {big} against 16384, {key}: "
                             f"{per[1] / per[0]:.2f}")
        lines += ["", "FIRE steps at fixed cell, no list build (median over rounds, per step):",
                  "", "| N | 1 thread, us | 2 threads, us | ratio | builds | control |",
                  "|---:|---:|---:|---:|---:|---:|"]
        for e in r["fire_steps"]:
            a, b = ms(e, "1 thread"), ms(e, "2 threads")
            lines.append(f"| {e['n']} | {a * 1e6:.0f} | {b * 1e6:.0f} | {a / b:.2f} | "
                         f"{max(e['builds'].values()) - 1} | {_control_ratio(e)} |")
        lines += ["", "FIRE from random (phi = 0.88) to max|F_i| < 1e-8, time to the result:",
                  "", "| N | skin, d | threads | s | steps | builds | one build, s | builds' share |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for e in r["fire_from_random"]:
            for key in ("1 thread", "2 threads"):
                x = e[key]
                share = x["builds"] * x["build_s"] / x["seconds"]
                skin = "0.2" if e.get("skin") is None else f"{e['skin']:g}"
                lines.append(f"| {e['n']} | {skin} | {key} | {x['seconds']:.1f} | {x['steps']} | "
                             f"{x['builds']} | {x['build_s']:.3f} | {share:.0%} |")
            a, b = e["1 thread"], e["2 threads"]
            lines.append(f"| {e['n']} | {skin} | ratio | {a['seconds'] / b['seconds']:.2f} | "
                         f"per step {(a['seconds'] / a['steps']) / (b['seconds'] / b['steps']):.2f}"
                         " | | | |")
        lines += ["", "Hessian assembly (median over interleaved calls):", "",
                  "| N | 1 thread, ms | 2 threads, ms | ratio | control |",
                  "|---:|---:|---:|---:|---:|"]
        for e in r["hessian"]:
            a, b = ms(e, "1 thread"), ms(e, "2 threads")
            lines.append(f"| {e['n']} | {a * 1e3:.1f} | {b * 1e3:.1f} | {a / b:.2f} | "
                         f"{_control_ratio(e)} |")
        s = r.get("scale")
        if s:
            j, q = s["jam"], s["aqs"]
            begun = f"from a checkpoint after {s['start']['step']} AQS steps" if j is None \
                else f"jammed at p = {s['pressure']:g}"
            lines += ["", f"Scale run on {s['threads']} threads: N = {s['n']} {begun}, then "
                      f"{q.get('steps_done', s['aqs_steps'])} of {s['aqs_steps']} AQS steps of "
                      f"{s.get('strain_step', 1e-4):g}:", "",
                      "| stage | s | force evaluations | list builds | peak memory, MB |",
                      "|---|---:|---:|---:|---:|"]
            if j is not None:
                lines.append(f"| jam (p = {j['pressure']:.3g}, phi = {j['phi']:.5f}, "
                             f"{j['iterations']} minimisations) | {j['seconds']:.0f} | "
                             f"{j['steps']:,} | {j['builds']} | {j['peak_mb']:.0f} |")
            lines.append(f"| AQS | {q['seconds']:.0f} | {q['force_evaluations']:,} | "
                         f"{q['builds']} | {q['peak_mb']:.0f} |")
            if q.get("failure"):
                lines += ["", f"The run stopped: {q['failure']} (the failed relaxation's time "
                          "is in the seconds; its evaluations are not counted)"]
        t = r.get("scale_trace")
        if t:
            lines += ["", f"AQS increment {t['step']} from {t['file']}, FIRE on {t['threads']} "
                      f"threads to fmax = {t['fmax']:.3g} (converged: {t['converged']}):", "",
                      "| steps | s | max|F| / fmax | energy | shear stress | contacts | made | "
                      "broken |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
            lines += [f"| {w['steps']:,} | {w['seconds']:.0f} | {w['fmax_ratio']:.3g} | "
                      f"{w['energy']:.12g} | {w['shear_stress']:.6g} | {w['contacts']} | "
                      f"{w['made']} | {w['broken']} |" for w in t["rows"]]
        return "\n".join(lines)


STUDY = Threads


def scale_run(n, pressure, aqs_steps, n_threads, log, checkpoint=None, start=None,
              optimizer="fire", cap=1_000_000, strain_step=1e-4):
    """One jammed packing of ``n`` discs at ``pressure`` and its ``aqs_steps`` AQS steps of
    ``strain_step``, on ``n_threads``: seconds, optimiser steps (one force evaluation each,
    plus one per run), list builds and this process's peak memory after each stage.

    ``checkpoint``: a file that receives the packing (:func:`ase_granular.io.write_packing`)
    after every AQS step, with ``info`` keys ``scale_step`` (AQS steps done),
    ``scale_strain`` (their total strain) and ``scale_fmax`` (the AQS tolerance); the
    jammed packing also goes to a file of its own, ``-jam`` added to the name's stem
    (``ck.extxyz``: ``ck-jam.extxyz``), to start other shears from.
    ``start``: such a file to go on from instead of jamming (the same tolerance).  A
    relaxation that fails (the workflow's ``RuntimeError``) ends the run: the steps done
    are reported with the error, not lost in a traceback.  ``optimizer``: ``"fire"`` (the
    workflow's default) or ``"newton"`` (:class:`ase_granular.optimize.Newton`); ``cap``
    the most optimiser steps per relaxation (``quasistatic_shear``'s ``steps``)."""
    import os
    import resource

    from ase_granular import jam, quasistatic_shear
    from ase_granular.io import read_packing, write_packing
    from ase_granular.optimize import Newton
    from ase_granular.shear import default_fmax

    def peak_mb():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    def save(atoms, step, strain, fmax, path=checkpoint):
        if path is None:
            return
        frame = atoms.copy()
        frame.info.update(scale_step=step, scale_strain=strain, scale_fmax=fmax)
        write_packing(f"{path}.part", frame)
        os.replace(f"{path}.part", path)   # a killed run leaves a whole file

    out = {"n": n, "pressure": pressure, "threads": n_threads, "aqs_steps": aqs_steps,
           "optimizer": optimizer, "cap": cap, "strain_step": strain_step}
    with threads.threads(n_threads, min_discs=0):
        if start is None:
            atoms = random_packing(n, 0.84, seed=7)
            atoms.calc = calc = GranularCalculator()
            t0 = time.perf_counter()
            result = jam(atoms, pressure)
            out["jam"] = {"seconds": time.perf_counter() - t0, "steps": int(result["steps"]),
                          "iterations": int(result["iterations"]),
                          "pressure": float(result["pressure"]), "phi": float(result["phi"]),
                          "builds": int(calc.neighbour_list.builds), "peak_mb": peak_mb()}
            log(f"scale run: jammed in {out['jam']['seconds']:.0f} s")
            done, strain0, fmax = 0, 0.0, float(default_fmax(atoms))
            if checkpoint is not None:
                stem, ext = os.path.splitext(str(checkpoint))
                save(atoms, done, strain0, fmax, f"{stem}-jam{ext}")
                save(atoms, done, strain0, fmax)
        else:
            atoms = read_packing(start)
            done, strain0 = int(atoms.info["scale_step"]), float(atoms.info["scale_strain"])
            fmax = float(atoms.info["scale_fmax"])
            atoms.calc = calc = GranularCalculator()
            out["n"], out["jam"], out["start"] = len(atoms), None, {"file": str(start),
                                                                    "step": done}
            log(f"scale run: from {start}, {done} AQS steps done (strain {strain0:.4g})")
        def built():
            return 0 if calc.neighbour_list is None else int(calc.neighbour_list.builds)

        builds = built()
        records = []
        t0 = time.perf_counter()

        def step_done(record, atoms_now):
            records.append(record)
            if record["step"] > 0:
                save(atoms_now, done + record["step"], strain0 + record["strain"], fmax)
            log(f"scale run: AQS strain {strain0 + record['strain']:.4g}, "
                f"{record['force_evaluations']} evaluations")

        failure = None
        try:
            quasistatic_shear(atoms, aqs_steps * strain_step, strain_step, fmax=fmax,
                              progress=False,
                              callback=step_done, steps=cap,
                              optimizer=Newton if optimizer == "newton" else None)
        except RuntimeError as error:      # the relaxation's cap: report what was done
            failure = str(error)
            log(f"scale run: stopped after {max(len(records) - 1, 0)} AQS steps: {failure}")
        out["aqs"] = {"seconds": time.perf_counter() - t0,
                      "force_evaluations": int(sum(r["force_evaluations"] for r in records)),
                      "builds": built() - builds, "peak_mb": peak_mb(),
                      "steps_done": max(len(records) - 1, 0), "failure": failure,
                      "per_step": [int(r["force_evaluations"]) for r in records],
                      "shear_stress": [r["shear_stress"] for r in records]}
    return out


def trace_increment(start, max_steps, n_threads, log, strain_step=1e-4, every=50_000):
    """One AQS increment of ``strain_step`` from the checkpoint ``start`` (:func:`scale_run`),
    relaxed as the workflow relaxes it (:func:`ase_granular.optimize.relax`: FIRE, at the
    checkpoint's tolerance) for at most ``max_steps``, with a row about every ``every``
    steps: the steps, seconds, max|F| over the tolerance, the energy, the shear stress and
    the contacts between non-rattlers.  Whether a relaxation that does not converge is still
    on its way down (an avalanche) or has stalled.  The checkpoint written after the jam
    is relaxed only to the jam's tolerance (the workflow's step 0 relaxes it to the AQS
    one first), so trace from one written after an AQS step."""
    from ase_granular.analysis import contact_network, packing_summary
    from ase_granular.cell import apply_shear
    from ase_granular.io import read_packing
    from ase_granular.optimize import relax
    from ase_granular.shear import stable_pairs

    atoms = read_packing(start)
    fmax = float(atoms.info["scale_fmax"])
    atoms.calc = GranularCalculator()
    out = {"file": str(start), "step": int(atoms.info["scale_step"]) + 1, "fmax": fmax,
           "threads": n_threads, "rows": [], "converged": False}
    with threads.threads(n_threads, min_discs=0):
        before = stable_pairs(contact_network(atoms))
        apply_shear(atoms, strain_step, atoms.cell.array.copy())
        t0 = time.perf_counter()

        def row(steps):
            network = contact_network(atoms)
            summary = packing_summary(atoms, network)     # the workflow's record of a state
            pairs = stable_pairs(network)
            w = {"steps": int(steps), "seconds": time.perf_counter() - t0,
                 "fmax_ratio": summary["fmax"] / fmax, "energy": summary["energy"],
                 "shear_stress": summary["shear_stress"], "contacts": len(pairs),
                 "made": len(pairs - before), "broken": len(before - pairs)}
            out["rows"].append(w)
            log(f"trace: {w['steps']} steps, {w['seconds']:.0f} s, max|F|/fmax "
                f"{w['fmax_ratio']:.3g}, E {w['energy']:.12g}, contacts {w['contacts']} "
                f"(+{w['made']} -{w['broken']})")

        def monitor(steps):
            if steps // every > (out["rows"][-1]["steps"] // every if out["rows"] else 0):
                row(steps)

        try:
            row(relax(atoms, fmax, steps=max_steps, monitor=monitor))
            out["converged"] = True
        except RuntimeError:           # not converged in max_steps: the last row says where
            if not out["rows"] or out["rows"][-1]["steps"] != max_steps:
                row(max_steps)
    return out

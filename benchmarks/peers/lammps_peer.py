"""The LAMMPS peer: single point, per-call time, minimisation and AQS on the harness's file.

The venv (``<venvs>``: any folder outside the repository; the PyPI wheel,
MPICH from its ``mpi`` extra)::

    python3 -m venv <venvs>/lammps
    <venvs>/lammps/bin/pip install 'lammps[mpi]' numpy

The wheel's ``liblammps.so`` needs ``libmpi.so.12``, which the ``mpich``
wheel puts in ``<venv>/lib``, off the loader's path: this script preloads it
from ``sys.prefix``.  Run it from the repository root (the harness does:
``python -m benchmarks point_peers|min_peers|aqs_peers --lammps-python
<venvs>/lammps/bin/python``), or by hand::

    <venvs>/lammps/bin/python benchmarks/peers/lammps_peer.py single --config c.npz
    ... percall --config c.npz [--target-s 1]
    ... min --config c.npz [--styles fire cg] [--repeats 3] [--fmax 1e-12]
    ... aqs --config c.npz [--styles fire cg] [--steps 500] [--strain-step 1e-4]

(``c.npz``: the configuration file of ``peer_common.py``.)  One JSON document
on stdout; progress on stderr.

The model: ``units lj``, ``dimension 2``, a triclinic prism (``lx = L``,
``ly = H``, ``xy`` from ``a2``), one atom type per distinct radius, mass 1,
one thread per MPI rank: one rank as the harness runs it, or ``R`` under
``mpirun -np R`` (``run_peer(..., ranks=R)``, the venv's MPICH ``mpirun``),
LAMMPS splitting the box among them (rank 0 answers).  ``alpha = 2``: ``pair_style harmonic/cut`` with
``pair_coeff i j k/2 (r_i + r_j)`` (``E = K (rc - r)^2``); any other alpha:
``pair_style lepton`` with ``k/alpha*(r_i + r_j - r)^alpha``.  Neighbour
list: ``neighbor 0.2 bin``, ``neigh_modify every 1 delay 0 check yes``.
Stress: ``compute pressure NULL virial``, negated (LAMMPS' pressure tensor
is ``-sigma``), on the 2D area.

- ``single``: ``run 0``; E, F (N x 2, the discs' order of the file), sigma.
- ``percall``: seconds per E+F+S at fixed positions, two ways: LAMMPS' own
  C++ loop (``run n pre no post no`` with the energy and the pressure tensor
  computed at every step by ``fix ave/time 1 1 1``, the list never rebuilt),
  and ``run 0`` called from Python (setup and a list build every call).
- ``min``: ``minimize 0.0 fmax maxiter maxeval`` with ``min_modify norm
  max`` (stops on the largest per-disc force vector, ASE's ``fmax``), fixed
  cell.  ``fire``: ``min_style fire``, ``timestep 0.1``, ``min_modify tmax
  5`` (``dt = 0.1``, ``dtmax = 0.5``: the package's ``fire_parameters`` for
  k = 1, unit mass; ``--fire-dt``, ``--fire-dtmax``), LAMMPS' other FIRE
  defaults; ``cg``: ``min_style cg``.  Wall time of ``minimize`` alone
  (setup of the box before the clock).
- ``aqs``: from the file's state, per step ``change_box all xy delta
  (strain_step * H) remap units box`` then the same ``minimize``; step 0
  relaxes the start.  Shear stress ``sigma_xy`` after each relaxation.
"""
import ctypes
import os
import re
import sys
import tempfile
import time

ctypes.CDLL(os.path.join(sys.prefix, "lib", "libmpi.so.12"), ctypes.RTLD_GLOBAL)
import numpy as np  # noqa: E402
from lammps import LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR, LMP_TYPE_VECTOR, lammps  # noqa: E402

from peer_common import (area, emit, load_config, log, max_force, medians,  # noqa: E402
                         parser, planar, species, versions, wrapped)

SKIN = 0.2
MAXITER, MAXEVAL = 10_000_000, 100_000_000
#: this process's MPI rank (MPICH's PMI_RANK): under ``mpirun -np R`` every rank runs this
#: script and LAMMPS splits the box among them; rank 0 alone logs, reads the log and answers
RANK = int(os.environ.get("PMI_RANK", "0"))
if RANK:
    def log(*args):
        pass


def tool_versions():
    v = versions(("lammps", "mpich", "numpy"))
    probe = lammps(cmdargs=["-screen", "none", "-log", "none", "-nocite"])
    v["lammps_version_int"] = probe.version()
    probe.close()
    return v


def pair_style(cfg):
    """The pair commands of the model (module docstring) and the style's name."""
    k, alpha = cfg["k"], cfg["alpha"]
    _, radii = species(cfg["radii"])
    pairs = [(a, b, float(radii[a] + radii[b])) for a in range(len(radii))
             for b in range(a, len(radii))]
    if alpha == 2.0:
        return "harmonic/cut", ["pair_style harmonic/cut"] + \
            [f"pair_coeff {a + 1} {b + 1} {k / 2!r} {s!r}" for a, b, s in pairs]
    return "lepton", [f"pair_style lepton {max(s for *_, s in pairs)!r}"] + \
        [f'pair_coeff {a + 1} {b + 1} "{k / alpha!r}*({s!r}-r)^{alpha!r}" {s!r}'
         for a, b, s in pairs]


def build(cfg, logfile="none", dt=0.1):
    """A LAMMPS instance holding the configuration (module docstring)."""
    lmp = lammps(cmdargs=["-screen", "none", "-log", logfile, "-nocite"])
    L, xy, H = planar(cfg["cell"])
    lmp.commands_string(f"""
units lj
dimension 2
atom_style atomic
boundary p p p
atom_modify map array
region box prism 0 {L!r} 0 {H!r} -0.5 0.5 {xy!r} 0 0
""")
    index, radii = species(cfg["radii"])
    lmp.command(f"create_box {len(radii)} box")
    lmp.command("mass * 1.0")
    n = len(index)
    x = np.zeros((n, 3))
    x[:, :2] = wrapped(cfg["positions"], cfg["cell"])
    lmp.create_atoms(n, list(range(1, n + 1)), (index + 1).tolist(), x.ravel().tolist())
    if lmp.get_natoms() != n:
        raise RuntimeError(f"LAMMPS created {lmp.get_natoms()} of {n} atoms")
    lmp.commands_list(pair_style(cfg)[1])
    lmp.commands_string(f"""
neighbor {SKIN} bin
neigh_modify every 1 delay 0 check yes
compute p all pressure NULL virial
thermo_style custom step pe c_p[1] c_p[2] c_p[4]
thermo_modify norm no
thermo 0
timestep {dt!r}
""")
    return lmp


def forces(lmp, n):
    """All discs' forces (N x 2, by atom id), gathered from every rank (a collective call)."""
    f = np.ctypeslib.as_array(lmp.gather_atoms("f", 1, 3)).reshape(n, 3)
    return np.array(f[:, :2])


def stress(lmp):
    """sigma (2x2, ASE's sign): minus LAMMPS' pressure tensor (already per 2D area)."""
    p = lmp.extract_compute("p", LMP_STYLE_GLOBAL, LMP_TYPE_VECTOR)
    return -np.array([[p[0], p[3]], [p[3], p[1]]])


def energy(lmp):
    return lmp.extract_compute("thermo_pe", LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR)


# ------------------------------------------------------------------ single, percall
def cmd_single(cfg, options):
    lmp = build(cfg)
    lmp.command("run 0 post no")
    n = len(cfg["radii"])
    out = {"style": pair_style(cfg)[0], "energy": energy(lmp), "forces": forces(lmp, n),
           "stress": stress(lmp), "area": area(cfg["cell"])}
    lmp.close()
    return out


def loop_per_step(lmp, steps, repeats=5):
    """Seconds per step of ``run steps`` (LAMMPS' own loop), median over ``repeats``."""
    # more than 1000 steps first: LAMMPS' spatial sort of the atoms (every 1000 steps)
    # has happened before the clock
    lmp.command(f"run {max(steps, 1001)} post no")
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        lmp.command(f"run {steps} pre no post no")
        times.append((time.perf_counter() - t0) / steps)
    times.sort()
    return {"median_s": float(np.median(times)), "p10_s": times[0], "p90_s": times[-1],
            "calls": steps * repeats}


def cmd_percall(cfg, options):
    n = len(cfg["radii"])
    steps = max(20, int(2e6 / n))
    lmp = build(cfg)
    lmp.command("fix efs all ave/time 1 1 1 c_thermo_pe c_p[1] c_p[2] c_p[4]")
    loop = loop_per_step(lmp, steps)
    log(f"run loop E+F+S: {loop['median_s'] * 1e6:.1f} us per step")
    lmp.command("unfix efs")
    run0 = medians(lambda: lmp.command("run 0 post no"), target_s=options.target_s)
    log(f"run 0 from Python: {run0['median_s'] * 1e6:.1f} us")
    builds = lmp.extract_global("ago")      # steps since the last list build
    lmp.close()
    return {"style": pair_style(cfg)[0], "steps_per_repeat": steps,
            "cases": {"loop_EFS": loop, "run0_EFS": run0},
            "steps_since_last_build": builds}


# ------------------------------------------------------------------ min, aqs
STAT = re.compile(r"Iterations, force evaluations = (\d+) (\d+)")
BUILDS = re.compile(r"Neighbor list builds = (\d+)")
CRITERION = re.compile(r"Stopping criterion = (.*)")


def min_commands(style, options):
    if style == "fire":
        return ["min_style fire",
                f"min_modify tmax {options.fire_dtmax / options.fire_dt!r} norm max"]
    if style == "cg":
        return ["min_style cg", "min_modify norm max"]
    raise ValueError(f"unknown minimiser {style!r}: fire or cg")


def log_stats(path):
    """Per ``minimize``: (iterations, force evaluations), stopping criteria, list builds."""
    text = open(path).read()
    return ([(int(a), int(b)) for a, b in STAT.findall(text)],
            [c.strip() for c in CRITERION.findall(text)],
            [int(b) for b in BUILDS.findall(text)])


def final_state(lmp, n):
    f, s = forces(lmp, n), stress(lmp)
    return {"energy_per_disc": energy(lmp) / n, "max_force": max_force(f),
            "pressure": float(-np.trace(s) / 2), "shear_stress": float(s[0, 1])}


def one_minimisation(cfg, style, options, folder):
    n = len(cfg["radii"])
    logfile = os.path.join(folder, f"min_{style}.log")
    lmp = build(cfg, logfile, dt=options.fire_dt)
    lmp.commands_list(min_commands(style, options))
    t0 = time.perf_counter()
    lmp.command(f"minimize 0.0 {options.fmax!r} {MAXITER} {MAXEVAL}")
    wall = time.perf_counter() - t0
    out = {"wall_s": wall, **final_state(lmp, n)}
    lmp.close()
    its, criteria, builds = log_stats(logfile) if RANK == 0 else ([(0, 0)], [""], [0])
    out.update(iterations=its[-1][0], force_evaluations=its[-1][1],
               stopping_criterion=criteria[-1], list_builds=builds[-1],
               converged=out["max_force"] < options.fmax)
    return out


def cmd_min(cfg, options):
    styles = options.styles or ["fire", "cg"]
    with tempfile.TemporaryDirectory() as folder:
        warm = build(cfg)                                   # library load, first allocations
        warm.command("minimize 0.0 1e-6 200 2000")
        warm.close()
        runs = {}
        for style in styles:
            runs[style] = [one_minimisation(cfg, style, options, folder)
                           for _ in range(options.repeats)]
            log(f"min {style}: {[round(r['wall_s'], 3) for r in runs[style]]} s, "
                f"{runs[style][0]['force_evaluations']} evaluations")
    return {"runs": runs, "commands": {s: min_commands(s, options) for s in styles}}


def one_aqs(cfg, style, options, folder, steps):
    n = len(cfg["radii"])
    H = planar(cfg["cell"])[2]
    logfile = os.path.join(folder, f"aqs_{style}.log")
    lmp = build(cfg, logfile, dt=options.fire_dt)
    lmp.commands_list(min_commands(style, options))
    tau, fmax = [], []
    t0 = time.perf_counter()
    for step in range(steps + 1):
        if step:
            lmp.command(f"change_box all xy delta {options.strain_step * H!r} remap units box")
        lmp.command(f"minimize 0.0 {options.fmax!r} {MAXITER} {MAXEVAL}")
        tau.append(float(stress(lmp)[0, 1]))
        fmax.append(max_force(forces(lmp, n)))
    wall = time.perf_counter() - t0
    lmp.close()
    its, criteria, builds = log_stats(logfile) if RANK == 0 else ([(0, 0)], [""], [0])
    return {"wall_s": wall, "force_evaluations": sum(e for _, e in its),
            "iterations": sum(i for i, _ in its), "list_builds": sum(builds),
            "stopping_criteria": {c: criteria.count(c) for c in set(criteria)},
            "tau": tau, "max_force": fmax}


def cmd_aqs(cfg, options):
    styles = options.styles or ["fire", "cg"]
    runs = {}
    with tempfile.TemporaryDirectory() as folder:
        one_aqs(cfg, styles[0], options, folder, 2)            # warm-up
        for style in styles:
            runs[style] = one_aqs(cfg, style, options, folder, options.steps)
            log(f"aqs {style}: {runs[style]['wall_s']:.2f} s, "
                f"{runs[style]['force_evaluations']} evaluations")
    return {"runs": runs, "steps": options.steps, "strain_step": options.strain_step,
            "commands": {s: min_commands(s, options) for s in styles}}


COMMANDS = {"single": cmd_single, "percall": cmd_percall, "min": cmd_min, "aqs": cmd_aqs}


def main():
    p = parser(__doc__, list(COMMANDS))
    p.add_argument("--fire-dt", type=float, default=0.1, help="FIRE's dt0 (min, aqs)")
    p.add_argument("--fire-dtmax", type=float, default=0.5, help="FIRE's dtmax (min, aqs)")
    options = p.parse_args()
    cfg = load_config(options.config)
    body = COMMANDS[options.command](cfg, options)
    body.update(n=len(cfg["radii"]), k=cfg["k"], alpha=cfg["alpha"], skin=SKIN,
                ranks=int(os.environ.get("PMI_SIZE", "1")))
    versions_now = tool_versions()
    if RANK == 0:
        emit(options.command, versions_now, body)


if __name__ == "__main__":
    main()

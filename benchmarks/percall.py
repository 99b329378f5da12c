"""Per-call cost at one N: through ASE, direct kernels, the numpy baseline, rebuilds.

Every ASE case has its own Atoms and calculator (so that one case's
anticipated properties do not leak into another) and sees a position change
before every timed call (two position sets ~1e-4 mean diameters apart,
alternated untimed), inside the reuse bound of the cached list, so the list
is built once, before timing.  The cases, timed interleaved (timing.py):

- ``ase_E``, ``ase_EF``, ``ase_EFS``: ``get_potential_energy()``,
  ``get_forces()``, ``get_forces() + get_stress()``;
- ``kernel_E``, ``kernel_EF``, ``kernel_EFS``: the compiled kernels
  ``energy``, ``energy_forces``, ``energy_forces_stress`` called directly on
  the calculator's pair view (``calc.pair_view(atoms)``; no state check, no
  list update);
- ``numpy_E``, ``numpy_EF``, ``numpy_EFS``: the peers' numpy + matscipy
  cached-pairs baseline (baseline.NumpyCached), same skin as ours;
- ``trivial_E``, ``trivial_EFS``: ASE's default machinery around no physics;
- rebuild cases (fewer rounds): ``build`` = ``NeighbourList.rebuild`` alone,
  ``matscipy_user`` = ``neighbour_list('ijS')`` with the same cutoffs on the
  user's positions and cell, ``matscipy_sorted`` = the same call on the
  spatially ordered, reduced-cell input that ``rebuild`` hands to matscipy
  (read from the view a rebuild returns: ``x_nc``, ``cell``, ``radius_n``),
  ``ase_EFS_skin0`` = ``get_forces() + get_stress()`` with skin = 0 (a
  rebuild at every call).
"""
import time

import numpy as np

from matscipy.neighbours import neighbour_list

from ase_granular.cell import planar_cell
from ase_granular.neighbours import NeighbourList
from ase_granular import kernels

from .baseline import NumpyCached, TrivialCalculator
from .systems import (ALPHA, K, Alternate, default_skin, packing, positions_frames,
                     with_calculator)
from .timing import Case, interleaved, interleaved_blocks

ASE_CALLS = {"E": ("get_potential_energy",), "EF": ("get_forces",),
             "EFS": ("get_forces", "get_stress")}


def ase_case(key, atoms, calls, frames):
    """Time ``calls`` (Atoms method names) on ``atoms`` after an untimed position change."""
    methods = [getattr(atoms, name) for name in calls]

    def run():
        for method in methods:
            method()
    case = Case(key, run, Alternate(atoms.arrays["positions"], frames))
    case.atoms = atoms
    return case


def ase_cases(atoms0, frames):
    """Ours through ASE (cached list) and the trivial ASE calculator."""
    cases = [ase_case(f"ase_{what}", with_calculator(atoms0), calls, frames)
             for what, calls in ASE_CALLS.items()]
    for what in ("E", "EFS"):
        atoms = atoms0.copy()
        atoms.calc = TrivialCalculator()
        cases.append(ase_case(f"trivial_{what}", atoms, ASE_CALLS[what], frames))
    return cases


def kernel_cases(atoms0):
    """The compiled kernels on a calculator's pair view; also returns the calculator's list."""
    atoms = with_calculator(atoms0)
    view = atoms.calc.pair_view(atoms)
    volume = abs(np.linalg.det(atoms.cell.array))
    return [Case("kernel_E", lambda: kernels.energy(view)),
            Case("kernel_EF", lambda: kernels.energy_forces(view)),
            Case("kernel_EFS", lambda: kernels.energy_forces_stress(view, volume))], \
        atoms.calc.neighbour_list


def numpy_cases(atoms0, frames, skin):
    """The numpy + matscipy cached-pairs baseline, with its own position array."""
    base = NumpyCached(atoms0, skin, K, ALPHA)
    xy = atoms0.positions[:, :2].copy()
    prepare = Alternate(xy, [f[:, :2].copy() for f in frames])
    return [Case("numpy_E", lambda: base(xy, forces=False, stress=False), prepare),
            Case("numpy_EF", lambda: base(xy, stress=False), prepare),
            Case("numpy_EFS", lambda: base(xy), prepare)]


def rebuild_cases(atoms0, frames, skin):
    """Our list build, matscipy alone (user order and sorted input), and skin = 0 via ASE."""
    radii = atoms0.arrays["radius"]
    positions, cell, pbc = atoms0.positions, atoms0.cell.array, atoms0.pbc
    H = planar_cell(cell, pbc)[0]
    nl = NeighbourList(radii.copy(), skin)
    snapshot = np.empty(positions.shape)
    view = nl.rebuild(positions, H, snapshot)
    # matscipy's input in a rebuild: the discs in the list's order, each wrapped
    # into the reduced cell (the view right after a build), z = 0
    sorted_xyz = np.zeros((len(positions), 3))
    sorted_xyz[:, :2] = view.x_nc
    sorted_cell = cell.copy()
    sorted_cell[:2, :2] = view.cell
    cutoff, sorted_cutoff = radii + 0.5 * skin, view.radius_n + 0.5 * skin
    return [
        Case("build", lambda: nl.rebuild(positions, H, snapshot)),
        Case("matscipy_user", lambda: neighbour_list("ijS", positions=positions, cell=cell,
                                                     pbc=pbc, cutoff=cutoff)),
        Case("matscipy_sorted", lambda: neighbour_list("ijS", positions=sorted_xyz,
                                                       cell=sorted_cell, pbc=pbc,
                                                       cutoff=sorted_cutoff)),
        ase_case("ase_EFS_skin0", with_calculator(atoms0, skin=0.0), ASE_CALLS["EFS"], frames),
    ]


def measure(n, rounds, batch_s, rebuild_rounds):
    """All per-call and rebuild cases at ``n`` discs; ``{key: summary}`` plus list facts."""
    atoms0 = packing(n)
    skin = default_skin(atoms0)
    frames = positions_frames(atoms0)
    kcases, nl = kernel_cases(atoms0)
    cases = ase_cases(atoms0, frames) + kcases + numpy_cases(atoms0, frames, skin)
    out = interleaved(cases, rounds, batch_s)
    out.update(interleaved(rebuild_cases(atoms0, frames, skin), rebuild_rounds, batch_s))
    out["facts"] = {"n": n, "skin": skin, "pairs_per_disc": nl.n_pairs / n,
                    "builds_while_timing_cached": _builds(cases)}
    return out


def _builds(cases):
    """List builds of each of our ASE cases (1 = built once before timing, never rebuilt)."""
    return {case.key: case.atoms.calc.neighbour_list.builds for case in cases
            if case.key.startswith("ase_")}


def per_disc_scaling(n_small, n_large, rounds, batch_s, spatial_numbering=False):
    """Cached E+F+S at two sizes timed interleaved (ASE and kernel), for the per-disc ratio.

    The per-N table measures each N minutes apart, so machine load can move
    their ratio; here both sizes alternate in the same rounds.  The stages of
    a call are timed next (``stage_*``, both sizes interleaved), so that the
    report can say which of them grows with N:

    - ``place``: the list update after a move (the positions read in the
      user's order and written in the list's spatial order, the snapshot
      for change detection copied in the same pass);
    - ``pairs``: the pair loop alone (``kernels.add_forces`` into a zeroed
      array, internal order);
    - ``to_user``: the forces put back into the user's order;
    - ``check``: the exact change check on an unchanged configuration (what
      ``get_stress()`` pays after ``get_forces()``).

    The benchmark system numbers its discs in random order, as a packing
    generator does.  ``spatial_numbering=True`` renumbers them once in the
    list's spatial order first (``atoms[calc.neighbour_list.order]``, what a
    user can do, as LAMMPS sorts its atoms): then the two conversions between
    the orders read and write memory almost sequentially.
    """
    atoms_by_n = {n: spatially_numbered(packing(n)) if spatial_numbering else packing(n)
                  for n in (n_small, n_large)}
    cases = []
    for n, atoms0 in atoms_by_n.items():
        frames = positions_frames(atoms0)
        cases.append(ase_case(f"ase_EFS_{n}", with_calculator(atoms0), ASE_CALLS["EFS"], frames))
        kernel = kernel_cases(atoms0)[0][2]
        kernel.key = f"kernel_EFS_{n}"
        cases.append(kernel)
    out = interleaved(cases, rounds, batch_s)
    # the stages afterwards, on their own (their arrays would otherwise share
    # memory and cache with the calls above and change their figures)
    del cases, kernel
    stages = [case for n, atoms0 in atoms_by_n.items()
              for case in stage_cases(n, atoms0, positions_frames(atoms0))]
    out.update(interleaved(stages, rounds, batch_s))
    for what in ("ase_EFS", "kernel_EFS") + tuple(f"stage_{s}" for s in STAGES):
        out[f"{what}_per_disc_ratio"] = ((out[f"{what}_{n_large}"]["median_s"] / n_large)
                                         / (out[f"{what}_{n_small}"]["median_s"] / n_small))
    out["sizes"] = [n_small, n_large]
    out["stages"] = list(STAGES)
    return out


STAGES = ("place", "pairs", "to_user", "check")


def spatially_numbered(atoms):
    """``atoms`` with its discs renumbered in the order of a fresh neighbour list."""
    probe = with_calculator(atoms)
    return atoms[probe.calc.pair_view(probe).order_n]


def stage_cases(n, atoms0, frames):
    """The stages of a cached E+F+S call at ``n`` discs, as separate cases (see above)."""
    mover = with_calculator(atoms0)     # its own list: the moves below change it
    mover.calc.pair_view(mover)
    moving_list = mover.calc.neighbour_list
    H = planar_cell(mover.cell.array, mover.pbc)[0]
    snapshot = np.empty((n, 3))         # as the calculator's, written in the same pass
    atoms = with_calculator(atoms0)
    calc = atoms.calc
    view = calc.pair_view(atoms)
    f = np.zeros((n, 2))
    moved = [frame.copy() for frame in frames]

    def zero_forces(_):
        f[...] = 0.0
    return [
        Case(f"stage_place_{n}",
             lambda: moving_list.update(moved[0], H, snapshot, same_cell=True),
             lambda i: moved.reverse()),
        Case(f"stage_pairs_{n}", lambda: kernels.add_forces(view, f), zero_forces),
        Case(f"stage_to_user_{n}", lambda: kernels.forces_to_user_order(f, view.rank_u)),
        Case(f"stage_check_{n}", lambda: calc.check_state(atoms)),
    ]


def thousand_energies(n, rounds):
    """Seconds for 1000 (position change + energy) calls, ours via ASE vs baseline vs trivial.

    Whole loops are timed (the position change included: it is part of
    "1000 evaluations with a position change each time"), interleaved, median
    over ``rounds``.
    """
    atoms0 = packing(n)
    frames = positions_frames(atoms0)
    ours = with_calculator(atoms0)
    trivial = atoms0.copy()
    trivial.calc = TrivialCalculator()
    base = NumpyCached(atoms0, default_skin(atoms0), K, ALPHA)
    xy = atoms0.positions[:, :2].copy()
    frames_xy = [f[:, :2].copy() for f in frames]

    def ase_loop(atoms):
        target = atoms.arrays["positions"]
        atoms.get_potential_energy()
        t0 = time.perf_counter()
        for i in range(1000):
            target[...] = frames[i % 2]
            atoms.get_potential_energy()
        return time.perf_counter() - t0, 1

    def numpy_loop():
        t0 = time.perf_counter()
        for i in range(1000):
            xy[...] = frames_xy[i % 2]
            base(xy, forces=False, stress=False)
        return time.perf_counter() - t0, 1

    return interleaved_blocks({"ours_ase_E": lambda: ase_loop(ours),
                               "numpy_E": numpy_loop,
                               "trivial_E": lambda: ase_loop(trivial)}, rounds)

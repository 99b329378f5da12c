"""Newton refinement with positions in double-double: force balance below the double floor.

Layer: optimisers.  Near the jamming point the overlaps shrink with the
pressure, and double positions (``eps L``, about ``1e-14`` for a cell of 50
diameters) no longer resolve them.  With the positions' low parts in
``atoms.arrays["positions_lo"]`` the calculator forms every overlap in
double-double (:mod:`ase_granular.extended`); :func:`refine` then relaxes the
discs to a force balance far below ``eps L`` by mixed-precision Newton
iterations, as in iterative refinement of a linear system:

- the residual, the forces, in double-double positions (the calculator);
- the step ``p = A^-1 F`` in double, ``A`` the Hessian on the double-double
  contacts with one disc pinned and the rattlers' floppy directions raised
  (:func:`newton_matrix`), one sparse factorisation
  (:func:`ase_granular.linalg.factorise`) per iteration;
- the update exact: ``x + t p`` in double-double
  (:func:`ase_granular.extended.add_displacement`), ``t`` halved until the
  point is better.

Each step is accepted by the energy (Armijo's sufficient decrease, the
energy itself from double-double overlaps) while its decrease is resolved,
and by the force norm near force balance, where the energy's changes
(``|F| |p|``, some 20 orders below the energy) fall beneath its rounding:
there each Newton step on a positive definite matrix shrinks the residual
by about ``kappa u`` (``kappa`` the Hessian's condition number, ``u`` the
unit roundoff) while that is below 1, so a handful of iterations take it
from the double floor to the double-double one.  Where the matrix is not
positive definite (a saddle), it is shifted (Levenberg and Marquardt: the
smallest of ``MIN_SHIFT``, ``10 MIN_SHIFT``, ... times the typical backbone
stiffness that is), the shift lowered tenfold after each step.

With ``pressure=p`` the cell is relaxed too, at the fixed 2D pressure ``p``,
with the cell's low parts (``atoms.info["cell_lo"]``) active: between disc
refinements, Newton's step of the cell on the relaxed enthalpy
(:func:`ase_granular.optimize.cellstep.cell_strain`, ``e = -C^-1 (s + p I)``
with ``C`` the relaxed elastic constants), applied in double-double
(:func:`ase_granular.extended.deform`) with the discs' linear non-affine
response added; a cell in double would resolve a strain to ``eps`` only,
which near jamming leaves a pressure error of ``B eps``, some ``1e-4 p`` at
``p = 1e-12``.

Derivation and the convergence argument: ``docs/theory.md``, "Newton in
double-double".
"""
from typing import NamedTuple

import numpy as np
import scipy.sparse

from ..backbone import rattlers, typical_stiffness
from ..calculator import granular_calculator
from ..cell import thickness
from ..elasticity import nonaffine_response
from ..extended import add_displacement, deform, restore, snapshot
from ..linalg import best_connected, factorise
from ..linalg import pin as pin_disc
from .cellstep import cell_force, cell_strain, check_pressure, default_cell_factor

#: what :attr:`Refinement.status` means
STATUS = {0: "converged", 1: "iterations", 2: "stalled", 3: "unstable"}

#: most halvings of a Newton step before the refinement counts as stalled
MAX_HALVINGS = 40

#: the Levenberg-Marquardt shifts of an indefinite backbone matrix, relative to its
#: typical stiffness: the first of MIN_SHIFT, 10 MIN_SHIFT, ... that is positive definite
MIN_SHIFT = 1e-12
MAX_SHIFT = 1e2

#: sufficient decrease of the energy (Armijo), and the relative change of the energy
#: below which its rounding hides it and the force norm decides instead
ARMIJO = 1e-4
ENERGY_RESOLUTION = 1e-9

#: the raise of a rattler's diagonal in :func:`newton_matrix`, relative to the typical
#: backbone stiffness
RATTLER_SHIFT = 1e-6

#: with the cell free: most cell steps, the largest strain of one, and the cell steps in a
#: row that may fail to halve the cell's force before the refinement counts as stalled
MAX_CELL_STEPS = 50
MAX_STRAIN_STEP = 0.05
CELL_PATIENCE = 5
#: halvings of a cell step, at most, until the discs refine after it
CELL_HALVINGS = 8

#: every strain free: (xx, yy, xy)
ALL_STRAINS = (True, True, True)


class Refinement(NamedTuple):
    """The outcome of :func:`refine`: ``status`` (a key of :data:`STATUS`), ``iterations``
    (Newton steps of the discs taken), ``fmax`` (the largest residual force
    reached), ``factorisations``, ``force_calls`` (evaluations of the forces),
    ``history`` (the largest force before each iteration, and at the end), and
    with the cell free ``cell_steps`` and ``cell_force`` (the largest row of the
    cell's generalised force reached; 0 at fixed cell)."""

    status: int
    iterations: int
    fmax: float
    factorisations: int
    force_calls: int
    history: tuple
    cell_steps: int = 0
    cell_force: float = 0.0

    @property
    def converged(self):
        return self.status == 0

    @property
    def message(self):
        return STATUS[self.status]


def largest_force(forces):
    """``max_i |F_i|`` of an N x 2 (or N x 3, z ignored) array."""
    f = np.asarray(forces)[:, :2]
    return float(np.sqrt(np.einsum("ij,ij->i", f, f).max(initial=0.0)))


def refine(atoms, fmax, *, max_iterations=50, pressure=None):
    """Relax ``atoms`` until every force is below ``fmax``, with positions in double-double.

    Parameters
    ----------
    atoms : ase.Atoms
        With a :class:`~ase_granular.GranularCalculator`; changed in place, both
        ``atoms.positions`` and ``atoms.arrays["positions_lo"]`` (created as
        zeros if absent).  The cell is not changed, unless ``pressure`` is given.
    fmax : float
        Force tolerance (energy / length), positive; it may lie far below the
        double-precision floor ``eps L k``.
    max_iterations : int
        Most Newton iterations (of the discs, for each cell).
    pressure : float, optional
        A fixed 2D pressure (energy per area): relax every in-plane cell strain
        too, until the cell's generalised force (as the package FIRE's at fixed
        pressure, :func:`~ase_granular.optimize.cellstep.cell_force`, its
        ``cell_factor`` ``sqrt(N)``) is below ``fmax`` as well, so the stress
        is ``-p I`` to within ``fmax sqrt(N) / A``.  Both parts of the cell
        change (``atoms.info["cell_lo"]``, created).

    Returns
    -------
    Refinement
        ``status`` 0 when converged.  Not converged: 1, iterations exhausted;
        2, a better point was not found in :data:`MAX_HALVINGS` halvings (the
        residual is at the double-double floor, or the Newton matrix is too
        ill-conditioned for double: ``kappa u >= 1``); 3, no backbone, or a
        shift up to :data:`MAX_SHIFT` did not make its matrix positive
        definite.  With the cell free, also 2 when the cell's force stopped
        halving for ``CELL_PATIENCE`` cell steps, or no halving of a cell step
        let the discs refine after it, and 1 after ``MAX_CELL_STEPS`` cell
        steps.  The atoms keep the last accepted positions (and cell).
    """
    if not 0.0 < fmax < np.inf:
        raise ValueError(f"fmax must be positive and finite, got {fmax}")
    pressure = check_pressure(pressure)
    calc = granular_calculator(atoms, "ase_granular.optimize.refine")
    if "positions_lo" not in atoms.arrays:
        atoms.arrays["positions_lo"] = np.zeros((len(atoms), 3))
    if pressure is None:
        return _refine_discs(atoms, calc, fmax, max_iterations)
    return _refine_with_cell(atoms, calc, fmax, max_iterations, pressure)


def _refine_with_cell(atoms, calc, fmax, max_iterations, pressure):
    """:func:`refine` with the cell free at ``pressure``: disc refinements and cell steps in
    turn (the module docstring), each cell step halved until the discs refine after it."""
    n = len(atoms)
    factor = default_cell_factor(n)
    totals = np.zeros(3, dtype=int)          # iterations, factorisations, force calls
    history = []

    def discs_refined():
        result = _refine_discs(atoms, calc, fmax, max_iterations)
        totals[:] += (result.iterations, result.factorisations, result.force_calls)
        history.extend(result.history)
        return result

    discs = discs_refined()
    best, since = np.inf, 0
    for cell_steps in range(MAX_CELL_STEPS + 1):
        g, worst, area = _cell_force(atoms, pressure, factor)
        keep = ~rattlers(calc.pair_view(atoms))
        status = None
        if not discs.converged:
            status = discs.status
        elif worst < fmax:
            status = 0
        elif worst < 0.5 * best:
            best, since = worst, 0
        else:
            since += 1
            status = 2 if since > CELL_PATIENCE else None
        if status is None and keep.sum() < 2:
            status = 3
        if status is None and cell_steps == MAX_CELL_STEPS:
            status = 1
        if status is not None:
            return Refinement(status, int(totals[0]), discs.fmax, int(totals[1]),
                              int(totals[2]), tuple(history), cell_steps, worst)
        response = nonaffine_response(atoms, np.eye(3), keep, check=False)
        totals[1] += 1
        strain, _ = cell_strain(response.born - response.relaxation(), g, area, pressure,
                                ALL_STRAINS, factor, MAX_STRAIN_STEP, 0.0)
        u = np.zeros((n, 2))
        u[keep] = response.u @ strain
        start, before = snapshot(atoms), discs
        t = 1.0
        for _ in range(CELL_HALVINGS):
            deform(atoms, t * np.array([[strain[0], 0.0], [strain[2], strain[1]]]))
            add_displacement(atoms, t * u)
            discs = discs_refined()
            if discs.converged:
                break
            # the step crossed an instability (the discs' matrix indefinite after it,
            # contacts opening): half of it
            restore(atoms, start)
            t *= 0.5
        else:                                # no halving let the discs refine: stalled
            discs = before._replace(status=2)
    raise AssertionError("unreachable")


def _cell_force(atoms, pressure, factor):
    """The cell's generalised force (:func:`~ase_granular.optimize.cellstep.cell_force`,
    every strain free), its largest row, and the area."""
    sigma = atoms.get_stress(voigt=True) * thickness(atoms.cell.array)   # per area
    area = abs(np.linalg.det(atoms.cell.array[:2, :2]))
    g, worst = cell_force(sigma[[0, 1, 5]], area, pressure, ALL_STRAINS, factor)
    return g, worst, area


def _refine_discs(atoms, calc, fmax, max_iterations):
    """:func:`refine` at fixed cell."""
    calls = factorisations = 0
    history = []

    def evaluate():
        nonlocal calls
        calls += 1
        return atoms.get_potential_energy(), atoms.get_forces()[:, :2]

    e, f = evaluate()
    shift = 0.0
    for iteration in range(max_iterations):
        largest = largest_force(f)
        history.append(largest)
        if largest < fmax:
            return Refinement(0, iteration, largest, factorisations, calls, tuple(history))
        H = calc.get_hessian(atoms)
        rattler = rattlers(calc.pair_view(atoms))
        pin = best_connected(H, rattler)
        if pin < 0:
            return Refinement(3, iteration, largest, factorisations, calls, tuple(history))
        typical = typical_stiffness(H.diagonal(), rattler)
        base = newton_matrix(H, rattler, pin, typical)
        shift = shift / 10.0 if shift > MIN_SHIFT else 0.0
        while True:                 # Levenberg-Marquardt: the smallest shift that is PD
            A = base if shift == 0.0 else base + scipy.sparse.identity(
                base.shape[0], format="csr") * (shift * typical)
            factor = factorise(A)
            factorisations += 1
            if not (factor.breakdown or factor.negative):
                break
            shift = MIN_SHIFT if shift == 0.0 else 10.0 * shift
            if shift > MAX_SHIFT:
                return Refinement(3, iteration, largest, factorisations, calls,
                                  tuple(history))
        p = factor.solve(f.ravel()).reshape(-1, 2)
        step = _accept(atoms, p, e, f, evaluate)
        if step is None:
            return Refinement(2, iteration, largest, factorisations, calls, tuple(history))
        e, f = step
    largest = largest_force(f)
    history.append(largest)
    return Refinement(0 if largest < fmax else 1, max_iterations, largest, factorisations,
                      calls, tuple(history))


def newton_matrix(H, rattler, pin, typical, shift=RATTLER_SHIFT):
    """The matrix of a refinement step: the whole Hessian ``H`` (CSR, every disc; changed
    in place), disc ``pin`` pinned (:func:`ase_granular.linalg.pin`), each rattler's
    diagonal raised by ``shift * typical``.

    The rattlers stay in the system: a rattler wedged between two backbone discs
    (two opposite contacts, the k < 3 rule's rattler) carries their force, and a
    backbone step that left it out pushed the discs to no avail (measured: 8
    iterations without progress).  The raise only fixes their floppy directions
    (a rattler without contacts, the transverse directions of one with one or
    two), along which its force has no component.
    """
    pin_disc(H, pin)
    if rattler.any():
        H = H + scipy.sparse.diags(np.repeat(rattler, 2) * (shift * typical), format="csr")
    return H


def _accept(atoms, p, e, f, evaluate):
    """Move ``atoms`` by ``t p`` (``t = 1, 1/2, ...``), in double-double, to the first point
    that is better than the start; its ``(energy, forces)``, or None (the start restored).

    Better: the energy falls by Armijo's sufficient decrease, ``E(t) <= E(0) - c t F.p``,
    where that decrease is resolved (above :data:`ENERGY_RESOLUTION` of the energy);
    where it is not (near force balance), the force norm falls.
    """
    hi = atoms.positions.copy()
    lo = atoms.arrays["positions_lo"].copy()
    slope = float(np.einsum("ij,ij->", f, p))       # -dE/dt at t = 0, > 0 for descent
    norm = float(np.einsum("ij,ij->", f, f))
    t = 1.0
    for _ in range(MAX_HALVINGS):
        add_displacement(atoms, t * p)
        e_t, f_t = evaluate()
        if t * slope > ENERGY_RESOLUTION * abs(e):
            better = e_t <= e - ARMIJO * t * slope
        else:
            better = float(np.einsum("ij,ij->", f_t, f_t)) < norm
        if better:
            return e_t, f_t
        atoms.positions = hi
        atoms.arrays["positions_lo"] = lo.copy()
        t *= 0.5
    return None

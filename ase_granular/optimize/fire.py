"""The compiled FIRE as an ``ase.optimize.Optimizer``: discs at fixed cell, or with the cell
free at a fixed 2D pressure.

Layer: minimisers (:mod:`ase_granular.optimize`).  :class:`FIRE` (Bitzek,
Koskinen, Gähler, Moseler and Gumbsch, PRL 97, 170201, 2006) is the face: ASE's
parameters, logfile, trajectory, observers and restart.  It hands the
calculator's pair view and the list's reuse bound to a compiled loop
(:mod:`ase_granular.optimize.fire_loops`, serial or threaded by the
calculator's chunk plan), which takes the steps of
:mod:`ase_granular.optimize.fire_step` until converged, out of steps or past
the bound, and writes the moves back into the user's positions (each disc
kept at the user's periodic image).  :func:`fire_parameters` chooses the time
steps from the contacts.

With the positions' low parts present (``atoms.arrays["positions_lo"]``,
:mod:`ase_granular.extended`), a fixed-cell run takes the same steps with the
positions in double-double: each step's forces from the calculator, whose
overlaps are then formed in double-double, and the move added exactly
(:func:`~ase_granular.optimize.fire_step.fire_extended_step` in a Python loop,
one calculator call a step).  Below the double-precision floor that is FIRE
for a packing that rearranges, where Newton's refinement cannot follow it.  At
fixed pressure the cell would move in double, so low parts are refused there.
"""
import numpy as np
from ase.optimize.optimize import DEFAULT_MAX_STEPS, Optimizer

from ..analysis import contact_network, mean_diameter, model_parameters
from ..calculator import granular_calculator
from ..cell import to_cartesian
from ..contact import stiffness_array
from ..extended import add_displacement
from ..io import RadiiTrajectory
from ..jit import jit
from .cellstep import DILATION_ONLY, check_pressure, checked_cell_mask, default_cell_factor
from .fire_loops import (fire_fixed_cell, fire_fixed_cell_threaded, fire_free_cell,
                         fire_free_cell_threaded)
from .fire_step import (CONVERGED, GO_ON, CellParameters, FireParameters, FireState,
                        fire_extended_step)
from .protocol import GranularOptimizer, refuse_low_parts, require_plain_atoms


class FIRE(GranularOptimizer, RadiiTrajectory, Optimizer):
    """FIRE (Bitzek et al., PRL 97, 170201, 2006) for GranularCalculator, compiled.

    Drop-in for ``ase.optimize.FIRE`` on an Atoms whose calculator is a
    :class:`~ase_granular.GranularCalculator` (no constraints, no filters):
    the same parameters and defaults, the same steps (ASE's algorithm without
    ``downhill_check``), ``run(fmax, steps)`` / ``irun``, logfile, trajectory and
    observers.  Without logfile and observers, steps run in one compiled loop
    that returns to Python only when the neighbour list must be rebuilt; with
    them, it returns after every step so that they see every step.
    ``irun`` yields once per such return.

    **Fixed pressure.** ``pressure=p`` (2D pressure, energy per area, i.e. ``-(s_xx + s_yy)/2 * Lz``
    in ASE stress units) relaxes the cell in the plane too, minimising
    ``E + p A``: ``cell_mask = (xx, yy, xy)`` chooses which strains are free
    (``xy`` is the simple shear that changes the tilt), ``cell_factor``
    (default ``sqrt(N)``, :func:`~ase_granular.optimize.cellstep.default_cell_factor`;
    ASE's ``UnitCellFilter`` takes N) scales the cell coordinates.  At
    convergence every disc force and every row of ``F^-T (p A I - W) /
    cell_factor`` (``W`` the virial) is below ``fmax``, so the stress is
    ``-p`` on the diagonal and 0 off it to within ``fmax * cell_factor / A``.
    The log shows the energy, not the enthalpy.

    **Positions in double-double.** With ``atoms.arrays["positions_lo"]`` at
    fixed cell, every step is the same but runs from Python, one calculator
    call each (the forces from the double-double overlaps), and moves both
    parts exactly (the module docstring); 10 to 20 times the cost of a compiled
    step (338 against 26 us at N = 1024, 877 against 84 us at N = 4096).  At
    fixed pressure low parts are refused (ValueError).

    Parameters
    ----------
    atoms : ase.Atoms
        With a GranularCalculator and no constraints.
    restart, logfile, trajectory, dt, maxstep, dtmax, Nmin, finc, fdec, astart, fa, a
        As ``ase.optimize.FIRE``.
    pressure : float, optional
        2D pressure (energy per area): relax the cell in the plane too.
    cell_mask : (bool, bool, bool) or "dilation"
        Which strains ``(xx, yy, xy)`` are free at fixed pressure, or the
        dilation only (:data:`~ase_granular.optimize.cellstep.DILATION_ONLY`).
    cell_factor : float, optional
        Scale of the cell coordinates (default ``sqrt(N)``).

    Notes
    -----
    Time steps: the defaults are ASE's (``dtmax = 1``), which is unstable for
    stiff contacts (``k = 1`` discs of unit mass: the largest vibration
    frequency is about 2) and makes FIRE restart over and over; at fixed
    pressure below about 1e-4 the cell then barely converges.
    ``FIRE(atoms, **ase_granular.optimize.fire_parameters(atoms))`` takes
    ``dt``, ``dtmax`` and ``maxstep`` from the contact stiffness, which
    converges where the defaults restart over and over.
    """

    fire_like = True        # the optimiser protocol: relax may choose its time steps

    def __init__(self, atoms, restart=None, logfile="-", trajectory=None, dt=0.1,
                 maxstep=None, dtmax=1.0, Nmin=5, finc=1.1, fdec=0.5, astart=0.1,
                 fa=0.99, a=0.1, pressure=None, cell_mask=(True, True, True),
                 cell_factor=None, **kwargs):
        require_plain_atoms(atoms, "FIRE", "ase.optimize.FIRE")
        granular_calculator(atoms, "ase_granular.optimize.FIRE")
        if atoms.constraints:
            raise ValueError("ase_granular.optimize.FIRE does not support constraints "
                             f"({atoms.constraints}): remove them, or use ase.optimize.FIRE")
        pressure = check_pressure(pressure)
        self.dt = float(dt)
        self.maxstep = float(self.defaults["maxstep"] if maxstep is None else maxstep)
        self.dtmax, self.Nmin, self.finc, self.fdec = dtmax, Nmin, finc, fdec
        self.astart, self.fa, self.a = astart, fa, a
        self.Nsteps = 0
        self.pressure = pressure
        self.cell_mask = checked_cell_mask(cell_mask)
        self.cell_factor = float(default_cell_factor(len(atoms)) if cell_factor is None
                                 else cell_factor)
        self._logs = logfile is not None   # ASE wraps even None in a Log object
        super().__init__(atoms, restart, logfile, trajectory, **kwargs)

    @property
    def vel(self):
        """FIRE's disc velocities (N x 2, the user's disc order), or None before a step."""
        if self._vel_internal is not None and self._vel_stale:
            self._vel_user = np.empty_like(self._vel_internal)
            self._vel_user[self._vel_order] = self._vel_internal
            self._vel_stale = False
        return self._vel_user

    @vel.setter
    def vel(self, value):
        self._vel_user = value
        # the compiled loop's copy in the list's order, valid while the list is
        # not rebuilt (a build replaces nl.order: the copy keeps its own)
        self._vel_internal = self._vel_list = self._vel_order = None
        self._vel_builds = -1
        self._vel_stale = False

    def initialize(self):
        self.vel = None
        self.vel_cell = np.zeros((2, 2))
        self._started = False
        self._H_ref = self.atoms.cell.array[:2, :2].copy()
        self._F = np.eye(2)

    def read(self):
        self.initialize()
        vel, self.dt = self.load()
        self.vel = np.asarray(vel, dtype=float).reshape(len(self.atoms), 2)
        self._started = True

    def step(self):
        """One FIRE step (as ``ase.optimize.FIRE.step``)."""
        self._advance(1, fmax2=-1.0)

    def irun(self, fmax=0.05, steps=DEFAULT_MAX_STEPS):
        self.fmax = fmax
        self.max_steps = self.nsteps + steps
        per_step = self._logs or bool(self.observers)
        if self.nsteps == 0 and per_step:
            self.log(self.optimizable.get_gradient())
            self.call_observers()
        while True:
            # the compiled loop tests convergence before each step, so a call
            # with no steps left still answers whether the state is converged
            todo = min(1, self.max_steps - self.nsteps) if per_step else \
                self.max_steps - self.nsteps
            status, done = self._advance(todo, fmax * fmax)
            self.nsteps += done
            if done and per_step:
                self.log(self.optimizable.get_gradient())
                self.call_observers()
            # converged as the user measures it: at the written-back positions
            # (rounding can lift a force over an fmax near the precision floor)
            converged = status == CONVERGED and (done == 0 or self._user_converged(fmax))
            yield converged
            if converged or self.nsteps >= self.max_steps:
                return

    def _user_converged(self, fmax):
        """Whether ``atoms.get_forces()`` (and at fixed pressure the cell's force) meet ``fmax``."""
        if self.pressure is not None:
            return True          # the generalised forces were tested; see the class notes
        forces = self.atoms.get_forces()
        return bool(np.einsum("ij,ij->i", forces, forces).max(initial=0.0) < fmax * fmax)

    def _advance(self, max_steps, fmax2):
        """Compiled steps from the current state of the atoms; write the result back.

        Returns ``(status, steps taken)``.  The neighbour list is brought up to
        date first (rebuilt if the last call left it expired).
        """
        atoms = self.atoms
        calc = atoms.calc
        if atoms.constraints:      # checked at every run and step: they may come later
            raise ValueError("ase_granular.optimize.FIRE does not support constraints "
                             f"({atoms.constraints}): remove them, or use ase.optimize.FIRE")
        granular_calculator(atoms, "ase_granular.optimize.FIRE")
        free = self.pressure is not None
        if "positions_lo" in atoms.arrays:
            if free:
                refuse_low_parts(atoms, "ase_granular.optimize.FIRE at fixed pressure")
            return self._advance_extended(max_steps, fmax2)
        if free and not np.allclose(atoms.cell.array[:2, :2], self._H_ref @ self._F,
                                    rtol=1e-12, atol=0):
            raise RuntimeError("the cell was changed outside the optimiser")
        pairs = calc.pair_view(atoms)
        nl = calc.neighbour_list
        bound = nl.reuse_bound
        if self._vel_list is nl and self._vel_builds == nl.builds:
            vel = self._vel_internal       # same list, same order: no reordering
        else:
            vel = np.zeros((len(atoms), 2)) if self.vel is None else self.vel[nl.order]
        state = FireState(self.dt, self.a, self.Nsteps, self._started)
        params = self._parameters()
        x_old = pairs.x_nc
        plan = calc.chunk_plan()
        if free:
            B_old = pairs.cell
            s = x_old @ np.linalg.inv(B_old)
            F = self._F.copy()
            B_ref = B_old @ np.linalg.inv(F)
            dilation = self.cell_mask == DILATION_ONLY
            flags = (True, True, False) if dilation else self.cell_mask
            cellp = CellParameters(float(self.pressure), self.cell_factor, *flags, dilation)
            args = (pairs, bound, s, B_ref, F, vel, self.vel_cell, params, state, cellp, fmax2,
                    max_steps)
            status, done, state = fire_free_cell(*args) if plan is None else \
                fire_free_cell_threaded(*args, *plan)
        else:
            if plan is None:
                status, done, state, x_new = fire_fixed_cell(pairs, bound, vel, params, state,
                                                             fmax2, max_steps)
            else:
                status, done, state, x_new = fire_fixed_cell_threaded(
                    pairs, bound, vel, params, state, fmax2, max_steps, *plan)
        state = FireState(*state)
        self.dt, self.a, self.Nsteps = float(state.dt), float(state.a), int(state.n_pos)
        self._started = bool(state.started)
        self._vel_internal, self._vel_list, self._vel_builds = vel, nl, nl.builds
        self._vel_order = nl.order
        self._vel_stale = True
        if done:
            positions = atoms.arrays["positions"]   # in place, as Atoms.set_positions does
            if free:
                H_new = self._H_ref @ F
                M = np.linalg.solve(atoms.cell.array[:2, :2], H_new)
                _write_free_cell(positions, nl.order, x_old, s @ (B_ref @ F), M)
                cell = atoms.cell.array.copy()
                cell[:2, :2] = H_new
                atoms.set_cell(cell)
                self._F = F
            else:
                _write_fixed_cell(positions, nl.order, x_old, x_new)
        if self.restart is not None:
            self.dump((self.vel, self.dt))
        return status, done

    def _advance_extended(self, max_steps, fmax2):
        """:meth:`_advance` with the positions in double-double, at fixed cell: each step's
        forces from the calculator (the overlaps in double-double), the step
        :func:`~ase_granular.optimize.fire_step.fire_extended_step`'s, the move added exactly
        (:func:`ase_granular.extended.add_displacement`)."""
        atoms = self.atoms
        vel = np.zeros((len(atoms), 2)) if self.vel is None else \
            np.array(self.vel, dtype=float).reshape(len(atoms), 2)
        state = (self.dt, self.a, self.Nsteps, self._started)
        params = self._parameters()
        done = 0
        while True:
            f = np.ascontiguousarray(atoms.get_forces()[:, :2])
            status, state, u = fire_extended_step(f, vel, params, FireState(*state), fmax2,
                                                  done, max_steps)
            if status != GO_ON:
                break
            add_displacement(atoms, u)
            done += 1
        self.dt, self.a, self.Nsteps = float(state[0]), float(state[1]), int(state[2])
        self._started = bool(state[3])
        self.vel = vel
        if self.restart is not None:
            self.dump((self.vel, self.dt))
        return status, done

    def _parameters(self):
        return FireParameters(float(self.dtmax), int(self.Nmin), float(self.finc),
                              float(self.fdec), float(self.astart), float(self.fa),
                              float(self.maxstep))


@jit
def _write_fixed_cell(positions, order, x_old, x_new):
    """The optimiser's moves into the user's positions, in place (z untouched):
    ``p_u += x_new - x_old``, which keeps every disc at the user's periodic image."""
    for k in range(order.shape[0]):
        u = order[k]
        positions[u, 0] += x_new[k, 0] - x_old[k, 0]
        positions[u, 1] += x_new[k, 1] - x_old[k, 1]


@jit
def _write_free_cell(positions, order, x_old, x_new, M):
    """Free cell: ``p_u = x_new + (p_u - x_old) M``.

    ``p_u - x_old`` is the lattice vector from the list's image of a disc to
    the user's, and ``M = H_old^-1 H_new`` deforms it with the cell.
    """
    for k in range(order.shape[0]):
        u = order[k]
        ix, iy = to_cartesian(positions[u, 0] - x_old[k, 0], positions[u, 1] - x_old[k, 1], M)
        positions[u, 0] = x_new[k, 0] + ix
        positions[u, 1] = x_new[k, 1] + iy


# ------------------------------------------------------------------ relaxation
def fire_parameters(atoms):
    """Time steps for FIRE-like optimisers (``dt``, ``dtmax``, ``maxstep``), from the contacts.

    FIRE moves discs of unit mass; its step is stable below ~2/omega_max.  The
    stiffest contact has stiffness ``phi''`` (:mod:`ase_granular.contact`) at
    the largest overlap (the median one for ``alpha < 2``, where ``phi''``
    diverges as contacts open), a few contacts per disc, so
    ``dtmax = 0.5 / sqrt(phi'')`` (0.5 for the harmonic model with ``k = 1``;
    larger for soft Hertzian contacts near jamming).  ``maxstep`` caps the
    norm of the whole move of one step at one mean diameter.
    """
    k, alpha = model_parameters(atoms)
    network = contact_network(atoms)
    delta = 1.0                # no contacts, or alpha = 2: the prefactor (alpha - 1) k
    if len(network) and alpha != 2.0:
        delta = network.overlap.max() if alpha > 2.0 else np.median(network.overlap)
    dtmax = 0.5 / float(np.sqrt(stiffness_array(delta, k, alpha)))
    return {"dt": 0.2 * dtmax, "dtmax": dtmax, "maxstep": mean_diameter(atoms)}

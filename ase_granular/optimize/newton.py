r"""Newton's method on the exact Hessian, globalised by a line search, with a FIRE fallback.

Layer: minimisers (:mod:`ase_granular.optimize`), on the calculator's public
seams (:meth:`~ase_granular.GranularCalculator.get_hessian`,
:meth:`~ase_granular.GranularCalculator.pair_view`), the backbone
(:mod:`ase_granular.backbone`) and the linear algebra (:mod:`ase_granular.linalg`).
:class:`Newton` is an ``ase.optimize.Optimizer``; one ``step()`` is one Newton
iteration or one bounded FIRE run.  An iteration relaxes the rattlers apart
(a Gauss-Newton step on their overlaps, neighbours held), then moves the
backbone along ``A p = F_B`` (the exact backbone Hessian, one disc pinned by
``c I``, the rattlers' rows decoupled; a kept ``L D L^T`` factor
preconditions truncated CG with Eisenstat-Walker forcing; optional
Levenberg-Marquardt shifts) by a strong Wolfe line search on pairwise energy
changes.  The compiled :class:`~ase_granular.optimize.fire.FIRE` runs while a
force exceeds ``newton_from`` times the median contact force, and wherever a
Newton step fails (why: :attr:`Newton.failures`).  ``pressure=p`` also relaxes
the cell in the plane to a minimum of ``E + p A`` (cell steps backtracked on
it, FIRE at fixed pressure where they fail or stall: :mod:`.newton_cell`);
:meth:`Newton.shear_predictor`
applies a shear increment (simple or pure) with the backbone's linear response.
Convergence is ASE's (every ``|F_i|`` below ``fmax``; at fixed pressure the
cell's generalised force too), down to the precision floor of the forces.
Derivations: ``docs/theory.md``, section "Newton on the exact Hessian"; costs
and where it beats FIRE: ``docs/performance.md``, "Newton on the exact Hessian".
"""
from typing import NamedTuple

import numpy as np
from ase.optimize.optimize import DEFAULT_MAX_STEPS, Optimizer

from ..analysis import contact_network
from ..backbone import (BackboneSolver, RattlerPairs, energy_change, flagged_energy, rattlers,
                        relax_rattlers)
from ..cell import apply_shear, sheared_cell
from ..calculator import granular_calculator
from ..elasticity import nonaffine_response
from ..io import RadiiTrajectory
from .fire import FIRE, fire_parameters
from .linesearch import strong_wolfe
from .newton_cell import CellSteps
from .newton_options import NewtonOptions
from .protocol import Counters, GranularOptimizer, refuse_low_parts, require_plain_atoms

_EPS = float(np.finfo(float).eps)

#: what a ``step()`` did, in :attr:`Newton.last_method` and the log
NEWTON_STEP, FIRE_STEPS, RATTLER_STEP, CELL_STEP = "newton", "fire", "rattlers", "cell"


# ------------------------------------------------------------------ state
class Fallback(NamedTuple):
    """Newton's FIRE fallback between steps (``docs/theory.md``, the fallback to FIRE).

    ``warming``: the run is to start with FIRE (while a force is far above
    the start threshold); ``goal``: FIRE's goal, the largest force (None:
    Newton's turn); ``chunk``: the FIRE steps of the next FIRE run;
    ``factor``: the next goal's fraction of the force where Newton failed;
    ``fire``: the FIRE that goes on towards the goal (None: a fresh one);
    ``cell``: whether that FIRE relaxes the cell too (at fixed pressure, after
    the cell's own steps failed or stalled; its goal then bounds the cell's
    generalised force as well).
    """

    warming: bool
    goal: float | None
    chunk: int
    factor: float
    fire: object
    cell: bool = False


# ------------------------------------------------------------------ the optimiser
class Newton(CellSteps, GranularOptimizer, RadiiTrajectory, Optimizer):
    """Newton's method on the exact Hessian for GranularCalculator, at fixed cell or pressure.

    An ``ase.optimize.Optimizer``: ``run(fmax, steps)``, ``irun``, ``step()``,
    logfile, trajectory and observers as usual.  Each step is a Newton
    iteration on the backbone (factorisations reused as CG preconditioners)
    after a compiled relaxation of the rattlers, globalised by a line search
    on the energy; far from a minimum, where the Hessian is indefinite or
    where a step fails, it falls back by itself to the package's FIRE for a
    bounded number of steps and then tries Newton again.  See the module
    docstring for the method, the rattlers and the translations.

    Parameters
    ----------
    atoms : ase.Atoms
        With a :class:`~ase_granular.GranularCalculator` and no constraints;
        the cell is not changed.
    restart : None
        Not supported (a factorisation is not worth a restart file).
    logfile, trajectory
        As ``ase.optimize.Optimizer``; the log also names what each step
        did (``newton``, ``rattlers`` or ``fire``).
    maxstep : float, optional
        Largest move of one disc in a Newton step (length); default a tenth
        of the mean diameter.
    newton_from : float or None
        FIRE first while a force exceeds this times the median contact force
        (``docs/theory.md``, "The FIRE fallback, and the start"); None:
        Newton from the start.
    fire_steps, max_fire_steps : int
        Most FIRE steps of the first FIRE run towards a goal (at the start,
        or after a failed Newton step), doubled for each further run until
        the goal is met, up to ``max_fire_steps``.
    cg_maxiter : int
        CG iterations on a stale factor before the matrix is factorised
        afresh (and on a fresh factor before its direction is used as is).
    c1, c2 : float
        The Wolfe constants of the line search (sufficient decrease,
        curvature), ``0 < c1 < c2 < 1``.
    max_evaluations : int
        Energy evaluations of one line search, at most.
    min_shift, max_shift, max_shifted_steps
        Where the backbone Hessian is indefinite, the step solves
        ``(A + s m I) p = F_B`` with the smallest relative shift ``s`` (from a
        tenth of the most negative pivot, at least ``min_shift``, up tenfold)
        that is positive definite, at most ``max_shift`` (Levenberg and
        Marquardt; ``docs/theory.md``, "Levenberg-Marquardt shifts"), for at
        most ``max_shifted_steps`` steps in a row before FIRE takes over
        (0, the default: FIRE at once; a shifted step costs a factorisation,
        and in none of the measured workflows did shifts pay for themselves:
        ``docs/performance.md``).
    rattler_shift, rattler_overshoot : float
        Relative shift of a rattler's Gauss-Newton matrix (for the directions
        no contact holds), and how far past contact a rattler step aims (in
        units of its overlap).

    pressure : float, optional
        2D pressure (energy per area): relax the cell in the plane too
        (``docs/theory.md``, "Fixed pressure: the cell step": each cell step
        lowers the enthalpy, and FIRE at fixed pressure takes over where no
        step does or the cell's force stops halving).
    cell_mask : (bool, bool, bool) or "dilation"
        Which strains ``(xx, yy, xy)`` are free at fixed pressure, or the
        dilation only (:data:`~ase_granular.optimize.cellstep.DILATION_ONLY`).
    cell_factor : float, optional
        Scale of the cell's generalised force in the convergence test
        (default ``sqrt(N)``, as :class:`~ase_granular.optimize.FIRE`).
    max_strain_step : float
        Largest strain component of one cell step.

    Attributes
    ----------
    options : NewtonOptions
        The parameters above, checked; each is also a read-only attribute
        (``opt.maxstep``, ``opt.c1``, ...).
    n_force_calls : int
        Evaluations of energy and forces through the calculator (FIRE's
        counted as its steps + 1 a run, as the peer workflows count them).
    n_hessian_calls, n_factorisations, n_solves, n_cg_iterations : int
        Hessian assemblies, sparse factorisations, triangular solves with
        a factor (one per CG iteration), CG iterations.
    n_newton_steps, n_rattler_steps, n_fallbacks, n_fallback_steps : int
        Accepted Newton steps, rattler relaxations, FIRE runs (the first of
        a run included) and the FIRE steps in them.
    n_cell_steps : int
        Cell steps at fixed pressure.
    failures : dict
        Why Newton steps failed (and FIRE took over), by reason, counted.
    last_method : str or None
        What the last ``step()`` did: ``"newton"``, ``"rattlers"`` (only
        rattlers had to move), ``"fire"`` or ``"cell"``.
    """

    predicts = True         # the optimiser protocol: shear_predictor, kept over a shear run

    def __init__(self, atoms, restart=None, logfile="-", trajectory=None, *, maxstep=None,
                 newton_from=1e-3, fire_steps=200, max_fire_steps=25_600, cg_maxiter=10,
                 c1=1e-4, c2=0.5, max_evaluations=12, rattler_shift=1e-6,
                 rattler_overshoot=1.0, min_shift=1e-10, max_shift=10.0, max_shifted_steps=0,
                 pressure=None, cell_mask=(True, True, True), cell_factor=None,
                 max_strain_step=0.02, **kwargs):
        require_plain_atoms(atoms, "Newton", "an ASE optimiser such as ase.optimize.BFGS")
        _check_atoms(atoms)
        if restart is not None:
            raise ValueError("Newton keeps no restart file: pass restart=None")
        self.options = NewtonOptions.checked(
            atoms, maxstep=maxstep, newton_from=newton_from, fire_steps=fire_steps,
            max_fire_steps=max_fire_steps, cg_maxiter=cg_maxiter, c1=c1, c2=c2,
            max_evaluations=max_evaluations, rattler_shift=rattler_shift,
            rattler_overshoot=rattler_overshoot, min_shift=min_shift, max_shift=max_shift,
            max_shifted_steps=max_shifted_steps, pressure=pressure, cell_mask=cell_mask,
            cell_factor=cell_factor, max_strain_step=max_strain_step)
        self.n_cell_steps = 0
        self._compression = 0.0
        self._cell_watch = (None, 0)
        self.n_force_calls = 0
        self.n_hessian_calls = 0
        self.n_newton_steps = 0
        self.n_rattler_steps = 0
        self.n_fallbacks = 0
        self.n_fallback_steps = 0
        self.last_method = None
        self.failures = {}
        super().__init__(atoms, None, logfile, trajectory, **kwargs)

    def initialize(self):
        self.solver = BackboneSolver(self.min_shift, self.max_shift, self.max_shifted_steps)
        self._rattler_pairs = RattlerPairs()
        self._start_run()

    def _start_run(self):
        warming = self.newton_from is not None and not getattr(self, "_predicted", False)
        self._predicted = False
        self._fallback = Fallback(warming=warming, goal=None, chunk=self.fire_steps,
                                  factor=0.1, fire=None)
        self._shifted_steps = 0
        self._previous_norm = None
        self._eta = 0.1
        self._cell_watch = (None, 0)      # (reference cell force, cell steps since)

    def counters(self):
        """The optimiser protocol's :class:`~ase_granular.optimize.protocol.Counters`."""
        return Counters(steps=int(self.nsteps), force_evaluations=self.n_force_calls,
                        solves=self.n_solves, fallbacks=self.n_fallbacks)

    def todict(self):
        out = super().todict()
        out.update(newton_from=self.newton_from, fire_steps=self.fire_steps,
                   cg_maxiter=self.cg_maxiter, pressure=self.pressure,
                   cell_mask=self.cell_mask, cell_factor=self.cell_factor)
        return out

    def gradient_converged(self, gradient):
        """ASE's test (every ``|F_i| < fmax``), and at fixed pressure the cell's too."""
        if not super().gradient_converged(gradient):
            return False
        return self.pressure is None or self._cell_residual()[1] < self.fmax

    # ------------------------------------------------------------ ASE protocol
    def irun(self, fmax=0.05, steps=DEFAULT_MAX_STEPS):
        _check_atoms(self.atoms)
        self._start_run()
        self._evaluate()                   # counted here, not hidden in ASE's first call
        return super().irun(fmax=fmax, steps=steps)

    def step(self):
        """One Newton iteration (after the rattlers' relaxation), or one bounded FIRE run."""
        _check_atoms(self.atoms)
        fmax = self.fmax or 0.0
        if self._fallback.cell:                # FIRE with the cell free, towards its goal
            if self._residual() > self._fallback.goal:
                self.last_method = FIRE_STEPS
                self._fire()
                return
            self._set_goal(None)
            self._fallback = self._fallback._replace(chunk=self.fire_steps)
            self._cell_watch = (None, 0)
        if self.pressure is not None and _largest(self._evaluate()[1]) < fmax:
            self._set_goal(None)               # the discs are relaxed: move the cell
            if self._cell_stalled():
                self.last_method = FIRE_STEPS
                self._fire_with_cell("cell stalled")
            elif not self._cell_step():
                self.last_method = FIRE_STEPS
                self._fire_with_cell("cell line search")
            else:
                self.last_method = CELL_STEP
            return
        if self._fallback.warming:
            self._fallback = self._fallback._replace(warming=False)
            threshold = self._threshold()
            _, forces = self._evaluate()
            if threshold is not None and _largest(forces) > threshold:
                self._set_goal(max(threshold, fmax))
        if self._fallback.goal is not None:
            _, forces = self._evaluate()
            if _largest(forces) > self._fallback.goal:
                self.last_method = FIRE_STEPS
                self._fire()
                return
            self._set_goal(None)
            self._fallback = self._fallback._replace(chunk=self.fire_steps)
        outcome = self._newton_step()
        if outcome is not None:
            self.last_method = outcome
            return
        # Newton failed here: FIRE until the forces are a tenth of these (and below the
        # start threshold), in runs of a growing number of steps, then Newton again
        _, forces = self._evaluate()
        goal = self._fallback.factor * _largest(forces)
        # failed again in this run: FIRE goes further
        self._fallback = self._fallback._replace(factor=0.1 * self._fallback.factor)
        threshold = self._threshold()
        if threshold is not None:
            goal = min(goal, threshold)
        self._set_goal(max(goal, fmax))
        self.last_method = FIRE_STEPS
        self._fire()

    def log(self, gradient=None):
        if self.logfile is None:
            return
        forces = self.atoms.get_forces()
        fmax = float(np.sqrt(np.einsum("ij,ij->i", forces, forces).max(initial=0.0)))
        energy = self.atoms.get_potential_energy()
        name = self.__class__.__name__
        if self.nsteps == 0:
            self.logfile.write(f"{' ' * len(name)}  {'Step':>4} {'Energy':>22} {'fmax':>12}"
                               f"  method\n")
        method = (self.last_method or "-") if self.nsteps else "-"
        self.logfile.write(f"{name}:  {self.nsteps:4d} {energy:22.15e} {fmax:12.4e}  {method}\n")

    # ------------------------------------------------------------ evaluations
    def _evaluate(self):
        """``(E, F)`` at the current positions (F: N x 2); counts a real evaluation."""
        atoms = self.atoms
        calc = atoms.calc
        if calc.check_state(atoms) or "forces" not in calc.results:
            self.n_force_calls += 1
        energy = atoms.get_potential_energy()
        forces = atoms.get_forces()[:, :2]
        return energy, forces

    # ------------------------------------------------------------ Newton
    def _newton_step(self):
        """One iteration: rattlers, then a globalised Newton step of the backbone.

        Returns what was done (``"newton"`` or ``"rattlers"``), or None if it
        failed and FIRE should take over.
        """
        atoms = self.atoms
        calc = atoms.calc
        n = len(atoms)
        fmax = self.fmax or 0.0
        _, forces = self._evaluate()
        H = calc.get_hessian(atoms)
        self.n_hessian_calls += 1
        rattler = rattlers(atoms.calc.pair_view(atoms))
        moved_rattlers = False
        if rattler.any():
            moved_rattlers = self._relax_rattlers(rattler, forces, fmax)
            if moved_rattlers is None:
                return self._fail("rattler stuck")
            if moved_rattlers:
                _, forces = self._evaluate()
                if _largest(forces) < fmax:
                    return RATTLER_STEP
        pairs = calc.pair_view(atoms)
        keep_n = ~rattler[pairs.order_n]
        # the whole force on each backbone disc, its rattlers' contacts included: a
        # rattler wedged between two backbone discs (two opposite contacts, no force
        # of its own to move it) still pushes them apart
        b = np.where(rattler[:, None], 0.0, forces).ravel()
        norm = float(np.sqrt(b @ b))
        if _largest(b.reshape(n, 2)) < fmax:
            return RATTLER_STEP if moved_rattlers else self._fail("rattlers only")
        solver = self.solver
        pin, typical = solver.system(H, rattler)
        if pin < 0:
            return self._fail("no backbone")
        tol = self._forcing(norm) * norm
        for attempt in range(2):
            if (attempt == 1 or solver.needs_factor(pin)) and \
                    not solver.factorise(H, pin, typical):
                return self._fail("indefinite")
            factor = solver.factor
            stale = not factor.current
            if factor.shift > 0.0:                 # the shifted matrix's own solution
                self._shifted_steps += 1
                if self._shifted_steps > self.max_shifted_steps:
                    solver.shift = 0.0
                    return self._fail("still indefinite")
                p = solver.solve(b)
                status = "shifted"
                if not float(p @ b) > 0.0:
                    return self._fail("not a descent direction")
            else:
                p, status = self._direction(H, b, tol, 0.25 * fmax)
                if p is None or status != "converged" and stale:
                    if stale:
                        continue                   # refactorise and retry
                    return self._fail("not a descent direction")
            if self._line_search(p, keep_n):
                self._previous_norm = norm if status == "converged" else None
                if factor.shift == 0.0:
                    self._shifted_steps = 0
                solver.accepted()                  # the positions moved; the shift lowered
                self.n_newton_steps += 1
                return NEWTON_STEP
            if not stale:
                return self._fail("line search")
        return self._fail("line search")

    def _fail(self, reason):
        """Record why a Newton step failed (``failures``); None, for FIRE to take over."""
        self.failures[reason] = self.failures.get(reason, 0) + 1
        return None

    def _forcing(self, norm):
        """Eisenstat and Walker's forcing term, choice 2, safeguarded, at most 0.1."""
        if self._previous_norm:
            eta = 0.9 * (norm / self._previous_norm) ** 2
            if 0.9 * self._eta ** 2 > 0.1:
                eta = max(eta, 0.9 * self._eta ** 2)
            eta = min(eta, 0.1)
        else:
            eta = 0.1
        self._eta = eta
        return eta

    def _relax_rattlers(self, rattler, forces, fmax):
        """Relax the rattlers against fixed neighbours; whether they moved (None: failed)."""
        magnitude = np.einsum("ij,ij->i", forces, forces)
        if not magnitude[rattler].max(initial=0.0) >= (0.1 * fmax) ** 2:
            return False
        if not np.any(self._rattlers_apart(rattler, fmax)):
            return None if magnitude[rattler].max() >= fmax * fmax else False
        self.n_rattler_steps += 1
        return True

    def _rattlers_apart(self, rattler, fmax):
        """Move the rattlers (mask, user order) off their overlaps, neighbours held
        (:func:`~ase_granular.backbone.relax_rattlers`, on the pairs of
        :class:`~ase_granular.backbone.RattlerPairs`: each moves by at most a
        quarter of their skin, at least the calculator's default, whatever the
        calculator's own skin); the displacements (internal order of those pairs)."""
        atoms = self.atoms
        pairs, cap = self._rattler_pairs(atoms)
        u, _ = relax_rattlers(pairs, rattler[pairs.order_n], min(cap, self.maxstep),
                              self.rattler_shift, self.rattler_overshoot, 20, 0.1 * fmax)
        if np.any(u):
            atoms.arrays["positions"][pairs.order_n, :2] += u
        return u

    def _direction(self, A, b, tol, row_tol):
        """``(p, status)``: the Newton direction by CG preconditioned with the factor.

        ``p`` is None if it is not a descent direction (or not finite).
        """
        p, iterations, status = self.solver.cg(A, b, tol, self.cg_maxiter, row_tol)
        if not (np.all(np.isfinite(p)) and float(p @ b) > 0.0):
            return None, status
        return p, status

    def _line_search(self, p, keep_n):
        """Move the atoms along ``p`` by a strong Wolfe step; True if they moved.

        ``p`` is capped so that no disc moves more than ``maxstep``, and ``t``
        (at most the ``t`` where the largest move is ``maxstep``) is found by
        :func:`~ase_granular.optimize.linesearch.strong_wolfe` on the energy
        with the rattlers relaxed: at ``x + t p`` the rattlers are moved off
        the backbone's way (:func:`relax_rattlers`); the energy change is
        summed pair by pair over the backbone's contacts, plus the change of
        the rattlers' contacts (the plain difference of energies if the
        neighbour list was rebuilt); the slope is ``-F . p``.  If it moved,
        the atoms are at the step found, otherwise back at the start.
        """
        atoms = self.atoms
        calc = atoms.calc
        n = len(atoms)
        step = p.reshape(n, 2)
        longest = _largest(step)
        if longest > self.maxstep:
            step = step * (self.maxstep / longest)
            longest = self.maxstep
        flat = step.ravel()
        energy, forces = self._evaluate()
        full = forces.ravel()
        slope = float(flat @ full)                    # -g(0)
        if not slope > 0.0:
            return False
        positions = atoms.arrays["positions"]
        start = positions[:, :2].copy()
        pairs = calc.pair_view(atoms)
        nl = calc.neighbour_list
        builds = nl.builds
        D = pairs.branch_vectors()
        i_p, j_p, radius_n = pairs.i_p, pairs.j_p, pairs.radius_n
        order = pairs.order_n.copy()
        rattler_u = np.empty(n, dtype=bool)
        rattler_u[order] = ~keep_n
        any_rattler = bool(rattler_u.any())
        rattler_energy = flagged_energy(pairs, ~keep_n) if any_rattler else 0.0
        u_n = np.ascontiguousarray(step[order])
        k, alpha = pairs.k, pairs.alpha
        reach = float(np.abs(start).max(initial=0.0)) + float(radius_n.max(initial=0.0))
        noise = 10.0 * _EPS * reach * float(np.abs(full).sum())
        t_max = max(1.0, self.maxstep / longest) if longest > 0.0 else 1.0
        fmax = self.fmax or 0.0

        def probe(t):
            """``(E(t) - E(0), g(t), ||F(t)||)`` at ``x + t p``, rattlers relaxed (the atoms
            are moved there)."""
            positions[:, :2] = start + t * step
            change_r = 0.0
            if any_rattler:
                self._rattlers_apart(rattler_u, fmax)
                trial = calc.pair_view(atoms)
                change_r = flagged_energy(trial, rattler_u[trial.order_n]) - rattler_energy
            new_energy, new_forces = self._evaluate()
            if calc.neighbour_list is nl and nl.builds == builds:
                change = energy_change(D, i_p, j_p, radius_n, keep_n, u_n, t, k, alpha) + change_r
            else:                  # a long step: the plain difference is far above its rounding
                change = new_energy - energy
            f = new_forces.ravel()
            return change, -float(f @ flat), float(np.sqrt(f @ f))

        search = strong_wolfe(probe, slope, c1=self.c1, c2=self.c2, t_max=t_max,
                              max_evaluations=self.max_evaluations, noise=noise,
                              initial_norm=float(np.sqrt(full @ full)))
        if search.t is None:
            positions[:, :2] = start
            return False
        if search.last != search.t:                  # the atoms are at the last step probed
            probe(search.t)
        return True

    # ------------------------------------------------------------ linear response
    def backbone_solve(self, rhs, rtol=1e-10):
        """Solve ``A u = rhs`` with the backbone Newton matrix of the current state.

        ``rhs`` (N x 2, the user's order; rattler rows ignored) should be
        orthogonal to the translations.  The factor preconditions CG (it is
        refreshed if CG stalls, or made if there is none).  Returns ``u``
        (N x 2, zero on the rattlers), or None if the backbone Hessian is not
        positive definite.
        """
        atoms = self.atoms
        H = atoms.calc.get_hessian(atoms)
        self.n_hessian_calls += 1
        return self.solver.solve_rhs(H, rattlers(atoms.calc.pair_view(atoms)), rhs, rtol,
                                     4 * self.cg_maxiter)

    def _response_solve(self, keep, rtol):
        """:meth:`backbone_solve` as :func:`~ase_granular.elasticity.nonaffine_response`
        asks for it: rows of the discs ``keep``, one column a strain; returns the
        solutions (a column without one left zero) and whether every column had one."""
        n = len(self.atoms)

        def solve(rhs):
            out = np.zeros_like(rhs)
            solved = True
            for c in range(rhs.shape[1]):
                full = np.zeros((n, 2))
                full[keep] = rhs[:, c].reshape(-1, 2)
                u = self.backbone_solve(full, rtol=rtol)
                if u is None:
                    solved = False
                else:
                    out[:, c] = u[keep].ravel()
            return out, solved

        return solve

    def shear_predictor(self, strain, reference_cell, *, refresh=False, mode="simple",
                        stretch=None):
        """Apply a shear strain increment with the linear-response prediction.

        From the current state (a minimum), sets the cell to ``reference_cell``
        sheared by ``strain`` (:func:`ase_granular.cell.apply_shear`, ``mode``
        ``"simple"`` or ``"pure"``, then stretched by ``stretch``: the discs
        follow affinely) and adds the non-affine response of the backbone to
        the increment, ``u = -A^-1 Xi de`` with ``Xi`` the affine forces
        of the strain (:func:`ase_granular.elasticity.affine_part`) and ``de``
        the increment as the deformation ``I + de = H^-1 H_new`` of the current
        cell (for simple shear at fixed volume the column ``2 eta_xy`` alone):
        the first-order change of the minimum with the strain,
        the solve the moduli make.  Near an instability (a soft mode) the
        linear response overshoots; so ``t u`` is kept with the largest
        ``t`` in ``1, 1/2, 1/4`` that lowers the energy below the affine
        state's (else none).  The next :meth:`run` starts with Newton.
        ``refresh`` factorises the Newton matrix at the current state first
        (else a stale factor preconditions CG).  Returns the displacement
        added (N x 2), or None (the affine strain alone).
        """
        atoms = self.atoms
        _check_atoms(atoms)
        cell = atoms.cell.array
        reference = np.asarray(reference_cell, dtype=float)
        if mode == "simple" and stretch is None:
            increment = [0.0, 0.0, strain - (cell[1, 0] - reference[1, 0]) / reference[1, 1]]
        else:
            target = sheared_cell(reference, strain, mode, stretch)
            M = np.linalg.solve(cell[:2, :2], target[:2, :2])
            increment = [M[0, 0] - 1.0, M[1, 1] - 1.0, M[1, 0]]
        keep = ~rattlers(atoms.calc.pair_view(atoms))
        u = None
        if keep.any() and any(e != 0.0 for e in increment):
            if refresh:
                self.solver.factor = None
            response = nonaffine_response(atoms, increment, keep,
                                          self._response_solve(keep, rtol=1e-3))
            if response.solved:
                u = np.zeros((len(atoms), 2))
                u[keep] = response.u[:, :, 0]
        apply_shear(atoms, strain, reference, mode, stretch)
        self.solver.stale()
        if u is None:
            return None
        positions = atoms.arrays["positions"]
        affine = positions[:, :2].copy()
        energy, _ = self._evaluate()
        for t in (1.0, 0.5, 0.25):
            positions[:, :2] = affine + t * u
            if self._evaluate()[0] < energy:
                self._predicted = True
                return t * u
        positions[:, :2] = affine
        return None

    # ------------------------------------------------------------ FIRE
    def _residual(self):
        """The largest force, and at fixed pressure the cell's generalised force if larger."""
        worst = _largest(self._evaluate()[1])
        return worst if self.pressure is None else max(worst, self._cell_residual()[1])

    def _threshold(self):
        """``newton_from`` times the median contact force (None without ``newton_from``)."""
        if self.newton_from is None:
            return None
        network = contact_network(self.atoms)
        return self.newton_from * (float(np.median(network.force)) if len(network) else 0.0)

    def _set_goal(self, goal, cell=False):
        """FIRE's goal (largest force; None: Newton's turn), and a fresh FIRE for it: the
        one FIRE of :meth:`_fire` goes on from run to run only towards the same goal.
        ``cell``: FIRE at fixed pressure, the goal bounding the cell's force too."""
        self._fallback = self._fallback._replace(goal=goal, fire=None, cell=bool(cell))

    def _fire(self):
        """One FIRE run from the current state towards the goal, of ``chunk`` steps at most
        (doubled for the next run, up to ``max_fire_steps``)."""
        atoms = self.atoms
        self.n_fallbacks += 1
        self._previous_norm = None
        fallback = self._fallback
        opt = fallback.fire
        if opt is None:                  # a new goal: a fresh FIRE; else it goes on
            cell = dict(pressure=self.pressure, cell_mask=self.cell_mask,
                        cell_factor=self.cell_factor) if fallback.cell else {}
            opt = FIRE(atoms, logfile=None, **cell, **fire_parameters(atoms))
            self._fallback = fallback = fallback._replace(fire=opt)
        start = opt.nsteps
        converged = opt.run(fmax=fallback.goal, steps=fallback.chunk)
        self.n_fallback_steps += int(opt.nsteps - start)
        self.n_force_calls += int(opt.nsteps - start) + 1
        self.solver.stale()                    # kept: it still preconditions
        # at fixed pressure FIRE tests the forces on its reference coordinates, f F^T
        # (F the cell's deformation since it started): converged by its test but not by
        # Newton's, the next run is a fresh FIRE, from F = I, where the two tests agree
        self._fallback = fallback._replace(chunk=min(2 * fallback.chunk, self.max_fire_steps),
                                           fire=None if converged else opt)


def _option(name):
    return property(lambda self: getattr(self.options, name),
                    doc=f"The option ``{name}`` (read-only: :attr:`Newton.options`).")


for _name in NewtonOptions._fields:      # opt.maxstep, opt.c1, ...: as ASE's optimisers have them
    setattr(Newton, _name, _option(_name))
for _name in ("n_factorisations", "n_solves", "n_cg_iterations"):     # the solver's counts
    setattr(Newton, _name, property(lambda self, _n=_name: getattr(self.solver, _n),
                                    doc=f"``{_name}`` of :attr:`Newton.solver`."))
del _name


# ------------------------------------------------------------------ helpers
def _largest(forces):
    """``max_i |F_i|`` of an N x 2 array."""
    return float(np.sqrt(np.einsum("ij,ij->i", forces, forces).max(initial=0.0)))


def _check_atoms(atoms):
    granular_calculator(atoms, "ase_granular.optimize.Newton")
    refuse_low_parts(atoms, "ase_granular.optimize.Newton")
    if atoms.constraints:      # checked at every run and step: they may come later
        raise ValueError("ase_granular.optimize.newton.Newton does not support constraints "
                         f"({atoms.constraints}): remove them, or use an ase.optimize optimiser")

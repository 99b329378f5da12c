"""FIRE with its inner loop compiled, for discs under GranularCalculator.

ASE's ``ase.optimize.FIRE`` spends about 180 us of Python per step before any
physics; here the steps run inside one compiled loop that calls the pair kernel
directly and leaves it only to rebuild the neighbour list, to log, or to call
observers (trajectories).
"""
import numba
import numpy as np
from ase import Atoms
from ase.optimize.optimize import DEFAULT_MAX_STEPS, Optimizer

from .calculator import GranularCalculator
from .kernels import accumulate_forces

CONVERGED, OUT_OF_STEPS, LIST_EXPIRED = 0, 1, 2


@numba.njit(cache=True)
def _fire_steps(pi, pj, shifts, s, B, B_inv, radii, k, alpha, s_build, allowance,
                vel, params, state, fmax2, max_steps):
    """Up to ``max_steps`` FIRE steps at fixed cell, in place on ``s`` and ``vel``.

    The same algorithm, step for step, as ``ase.optimize.FIRE`` (without
    downhill check): forces at the current positions, convergence test
    ``max_i |f_i|^2 < fmax2``, velocity mixing, a move capped at ``maxstep``
    (global norm).  ``params = (dtmax, Nmin, finc, fdec, astart, fa, maxstep)``;
    ``state = [dt, a, Nsteps, started]`` is carried between calls.  Stops early
    (LIST_EXPIRED) after a move that takes a disc ``allowance`` or further from
    its build-time position, where the neighbour list may no longer be complete.
    Returns ``(status, steps taken, energy at the last force evaluation)``.
    """
    dtmax, nmin, finc, fdec, astart, fa, maxstep = params
    dt, a, nsteps, started = state[0], state[1], state[2], state[3]
    n = s.shape[0]
    f = np.empty((n, 2))
    steps = 0
    status = OUT_OF_STEPS
    energy = 0.0
    while True:
        f[:] = 0.0
        energy = accumulate_forces(pi, pj, shifts, s, B, radii, k, alpha, f)
        fm2 = 0.0
        vf = 0.0
        ff = 0.0
        vv = 0.0
        for q in range(n):
            f2 = f[q, 0] * f[q, 0] + f[q, 1] * f[q, 1]
            fm2 = max(fm2, f2)
            ff += f2
            vf += vel[q, 0] * f[q, 0] + vel[q, 1] * f[q, 1]
            vv += vel[q, 0] * vel[q, 0] + vel[q, 1] * vel[q, 1]
        if fm2 < fmax2:
            status = CONVERGED
            break
        if steps >= max_steps:
            break
        if started:
            if vf > 0.0:
                mix = a * np.sqrt(vv) / np.sqrt(ff)
                for q in range(n):
                    vel[q, 0] = (1.0 - a) * vel[q, 0] + mix * f[q, 0]
                    vel[q, 1] = (1.0 - a) * vel[q, 1] + mix * f[q, 1]
                if nsteps > nmin:
                    dt = min(dt * finc, dtmax)
                    a *= fa
                nsteps += 1
            else:
                vel[:] = 0.0
                a = astart
                dt *= fdec
                nsteps = 0
        started = 1.0
        dr2 = 0.0
        for q in range(n):
            vel[q, 0] += dt * f[q, 0]
            vel[q, 1] += dt * f[q, 1]
            dr2 += (dt * vel[q, 0]) ** 2 + (dt * vel[q, 1]) ** 2
        scale = dt
        if np.sqrt(dr2) > maxstep:
            scale = dt * maxstep / np.sqrt(dr2)
        umax2 = 0.0
        for q in range(n):
            dx = scale * vel[q, 0]
            dy = scale * vel[q, 1]
            s[q, 0] += dx * B_inv[0, 0] + dy * B_inv[1, 0]
            s[q, 1] += dx * B_inv[0, 1] + dy * B_inv[1, 1]
            gx = s[q, 0] - s_build[q, 0]
            gy = s[q, 1] - s_build[q, 1]
            ux = gx * B[0, 0] + gy * B[1, 0]
            uy = gx * B[0, 1] + gy * B[1, 1]
            umax2 = max(umax2, ux * ux + uy * uy)
        steps += 1
        if not np.sqrt(umax2) < allowance:
            status = LIST_EXPIRED
            break
    state[0], state[1], state[2], state[3] = dt, a, nsteps, started
    return status, steps, energy


class FIRE(Optimizer):
    """FIRE (Bitzek et al., PRL 97, 170201, 2006) for GranularCalculator, compiled.

    Drop-in for ``ase.optimize.FIRE`` on an Atoms whose calculator is a
    :class:`~ase_granular.GranularCalculator` (no constraints, no filters):
    the same parameters and defaults, the same steps (ASE's algorithm without
    ``downhill_check``), ``run(fmax, steps)`` / ``irun``, logfile, trajectory and
    observers.  Without logfile and observers, steps run in one compiled loop
    that returns to Python only when the neighbour list must be rebuilt; with
    them, it returns after every step so that they see every step.
    ``irun`` yields once per such return.
    """

    def __init__(self, atoms, restart=None, logfile="-", trajectory=None, dt=0.1,
                 maxstep=None, dtmax=1.0, Nmin=5, finc=1.1, fdec=0.5, astart=0.1,
                 fa=0.99, a=0.1, **kwargs):
        if not isinstance(atoms, Atoms):
            raise TypeError("ase_granular.optimize.FIRE works on an Atoms object directly "
                            "(for filters use ase.optimize.FIRE)")
        if not isinstance(atoms.calc, GranularCalculator):
            raise TypeError("ase_granular.optimize.FIRE needs atoms.calc to be a "
                            "GranularCalculator")
        if atoms.constraints:
            raise ValueError("ase_granular.optimize.FIRE does not support constraints")
        self.dt = float(dt)
        self.maxstep = float(self.defaults["maxstep"] if maxstep is None else maxstep)
        self.dtmax, self.Nmin, self.finc, self.fdec = dtmax, Nmin, finc, fdec
        self.astart, self.fa, self.a = astart, fa, a
        self.Nsteps = 0
        self._logs = logfile is not None   # ASE wraps even None in a Log object
        super().__init__(atoms, restart, logfile, trajectory, **kwargs)

    def initialize(self):
        self.vel = None          # (N, 2), the user's disc order
        self._started = False

    def read(self):
        vel, self.dt = self.load()
        self.vel = np.asarray(vel, dtype=float).reshape(len(self.atoms), 2)
        self._started = True

    def step(self):
        """One FIRE step (as ``ase.optimize.FIRE.step``)."""
        self._advance(1, fmax2=-1.0)

    def irun(self, fmax=0.05, steps=DEFAULT_MAX_STEPS):
        self.fmax = fmax
        self.max_steps = self.nsteps + steps
        if self.nsteps == 0:
            self.log(self.optimizable.get_gradient())
            self.call_observers()
        converged = self.optimizable.converged(self.optimizable.get_gradient(), fmax)
        yield converged
        per_step = self._logs or bool(self.observers)
        while not converged and self.nsteps < self.max_steps:
            todo = 1 if per_step else self.max_steps - self.nsteps
            status, done = self._advance(todo, fmax2=fmax * fmax)
            self.nsteps += done
            if done and per_step:
                self.log(self.optimizable.get_gradient())
                self.call_observers()
            converged = status == CONVERGED
            yield converged

    def run(self, fmax=0.05, steps=DEFAULT_MAX_STEPS):
        converged = False
        for converged in self.irun(fmax=fmax, steps=steps):
            pass
        return converged

    def _advance(self, max_steps, fmax2):
        """Compiled steps from the current state of the atoms; write positions back.

        Returns ``(status, steps taken)``.  The neighbour list is brought up to
        date first (rebuilt if the last call left it expired).
        """
        atoms = self.atoms
        calc = atoms.calc
        nl, s_calc, B = calc.kernel_arguments(atoms)
        s = s_calc.copy()
        s_start = s.copy()
        vel = np.zeros((len(atoms), 2)) if self.vel is None else self.vel[nl.order]
        state = np.array([self.dt, self.a, self.Nsteps, float(self._started)])
        params = np.array([self.dtmax, self.Nmin, self.finc, self.fdec, self.astart,
                           self.fa, self.maxstep], dtype=float)
        status, done, _ = _fire_steps(
            nl.pi, nl.pj, nl.shifts, s, B, np.linalg.inv(B), nl.radii,
            float(calc.parameters["k"]), float(calc.parameters["alpha"]), nl.s_build,
            nl.motion_allowance(atoms.cell.array[:2, :2]), vel, params, state, fmax2,
            max_steps)
        self.dt, self.a, self.Nsteps = float(state[0]), float(state[1]), int(state[2])
        self._started = bool(state[3])
        self.vel = np.empty_like(vel)
        self.vel[nl.order] = vel
        if done:
            # move each disc by its displacement, keeping the user's choice of image
            positions = atoms.positions
            positions[nl.order, :2] += (s - s_start) @ B
            atoms.positions = positions
        self.dump((self.vel, self.dt))
        return status, done

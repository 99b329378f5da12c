"""FIRE with its inner loop compiled, for discs under GranularCalculator.

ASE's ``ase.optimize.FIRE`` spends about 180 us of Python per step before any
physics; here the steps run inside one compiled loop that calls the pair kernel
directly and leaves it only to rebuild the neighbour list, to log, or to call
observers (trajectories).

At fixed pressure the cell joins the degrees of freedom the way ASE's
``UnitCellFilter`` adds it: the cell is ``H = H_ref F`` with a deformation
gradient ``F`` (rows convention, ``a1`` kept along x, so ``F[0, 1] = 0``), discs
move with it affinely plus their own displacements, and FIRE minimises the
enthalpy ``E + p A`` (``p`` the 2D pressure, energy per area; ``A`` the cell
area) over both, with ``cell_factor * F`` as the cell coordinates.
"""
import numba
import numpy as np
from ase import Atoms
from ase.optimize.optimize import DEFAULT_MAX_STEPS, Optimizer

from .calculator import GranularCalculator
from .cell import deformation_norm, inverse_2x2
from .kernels import accumulate_forces_virial, add_forces, cartesian, to_cartesian
from .neighbours import within_reuse_bound

CONVERGED, OUT_OF_STEPS, LIST_EXPIRED = 0, 1, 2
_EPS = float(np.finfo(float).eps)


@numba.njit(cache=True)
def _fire_steps(pi, pj, image, lattice_shifts, s, B_ref, F, radii, k, alpha, s_build, H0_inv,
                reach, skin, vel, vel_cell, params, state, cell, fmax2, max_steps):
    """Up to ``max_steps`` FIRE steps, in place on ``s``, ``F`` and the velocities.

    The same algorithm, step for step, as ``ase.optimize.FIRE`` (without
    downhill check): forces at the current positions, convergence test (every
    generalised force row ``< fmax``), velocity mixing, a move capped at
    ``maxstep`` (global norm over all coordinates).  The cell in the list's
    basis is ``B = B_ref F``; ``s`` are fractional coordinates in it (the
    kernels read ``x = s B`` and the image vectors ``lattice_shifts B``).
    ``params = (dtmax, Nmin, finc, fdec, astart, fa, maxstep)``,
    ``state = [dt, a, Nsteps, started]`` (carried between calls),
    ``cell = (free, pressure, cell_factor, mask_xx, mask_yy, mask_xy)``.
    Stops early (LIST_EXPIRED) after a move past the list's reuse bound.
    Returns ``(status, steps taken)``; FIRE needs no energy, so none is summed.
    """
    dtmax, nmin, finc, fdec, astart, fa, maxstep = params
    dt, a, nsteps, started = state[0], state[1], state[2], state[3]
    free, pressure, cell_factor = cell[0] != 0.0, cell[1], cell[2]
    n = s.shape[0]
    f = np.empty((n, 2))        # generalised forces on the discs
    g = np.zeros((2, 2))        # generalised force on cell_factor * F
    w = np.empty(3)
    B = _matmul_2x2(B_ref, F)
    x = cartesian(s, B, np.empty((n, 2)))
    offsets = cartesian(lattice_shifts, B, np.empty_like(lattice_shifts))
    Bri = inverse_2x2(B_ref)
    Brit = ((Bri[0, 0], Bri[0, 1]), (Bri[1, 0], Bri[1, 1]))
    # at fixed cell the discs move in Cartesian coordinates (s is brought back
    # once, at the end); x_build are the build-time positions in this cell
    x_build = cartesian(s_build, B, np.empty((n, 2)))
    steps = 0
    status = OUT_OF_STEPS
    f[:] = 0.0                  # afterwards zeroed in the move pass, once used
    strain = deformation_norm(H0_inv, B)   # at fixed cell, for every step
    u_bound = np.inf            # a bound on the largest displacement since the build
    exact = True
    xabs = 0.0
    for q in range(n):
        xabs = max(xabs, abs(x[q, 0]), abs(x[q, 1]))
    slack = 4.0 * _EPS * (xabs + skin)    # rounding of a position update, generously
    while True:
        w[:] = 0.0
        if free:
            accumulate_forces_virial(pi, pj, image, offsets, x, radii, k, alpha, f, w)
            # d(E + pA)/dF = F^-T (p A I - W): W = sum D (x) f is -A times the stress
            area = abs(B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0])
            Fi = inverse_2x2(F)
            pa = pressure * area
            # g = F^-T [[wxx - pA, wxy], [wxy, wyy - pA]] / cell_factor
            g[0, 0] = (Fi[0, 0] * (w[0] - pa) + Fi[1, 0] * w[2]) / cell_factor
            g[0, 1] = (Fi[0, 0] * w[2] + Fi[1, 0] * (w[1] - pa)) / cell_factor
            g[1, 0] = (Fi[0, 1] * (w[0] - pa) + Fi[1, 1] * w[2]) / cell_factor
            g[1, 1] = (Fi[0, 1] * w[2] + Fi[1, 1] * (w[1] - pa)) / cell_factor
            g[0, 0] *= cell[3]
            g[1, 1] *= cell[4]
            g[1, 0] *= cell[5]
            g[0, 1] = 0.0          # a1 stays along x: no rotation of the cell
            for q in range(n):     # force on the reference positions x F^-1: f F^T
                fx, fy = f[q, 0], f[q, 1]
                f[q, 0] = fx * F[0, 0] + fy * F[0, 1]
                f[q, 1] = fx * F[1, 0] + fy * F[1, 1]
        else:
            add_forces(pi, pj, image, offsets, x, radii, k, alpha, f)
        fm2 = max(g[0, 0] ** 2 + g[0, 1] ** 2, g[1, 0] ** 2 + g[1, 1] ** 2)
        ff = vf = vv = 0.0          # sums over the cell's 2 x 2 (no temporaries)
        for r in range(2):
            for c in range(2):
                ff += g[r, c] * g[r, c]
                vf += vel_cell[r, c] * g[r, c]
                vv += vel_cell[r, c] * vel_cell[r, c]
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
        # FIRE's velocity update, v <- c1 v + c2 f, then v += dt f, in one pass
        c1, c2 = 1.0, 0.0
        if started:
            if vf > 0.0:
                c1, c2 = 1.0 - a, a * np.sqrt(vv) / np.sqrt(ff)
                if nsteps > nmin:
                    dt = min(dt * finc, dtmax)
                    a *= fa
                nsteps += 1
            else:
                c1 = 0.0
                a = astart
                dt *= fdec
                nsteps = 0
        started = 1.0
        c2 += dt
        # |v_new|^2 of v_new = c1 v + c2 f follows from the sums above, so the
        # move can be capped at maxstep in the same pass that updates v
        v2 = max(c1 * c1 * vv + 2.0 * c1 * c2 * vf + c2 * c2 * ff, 0.0)
        for r in range(2):
            for c in range(2):
                vel_cell[r, c] = c1 * vel_cell[r, c] + c2 * g[r, c]
        step_norm = dt * np.sqrt(v2)
        scale = dt if step_norm <= maxstep else dt * maxstep / step_norm
        if free:
            F += scale * vel_cell / cell_factor
            B = _matmul_2x2(B_ref, F)
            cartesian(lattice_shifts, B, offsets)
        umax2 = 0.0
        if free:
            # positions: x_ref += dx  <=>  s += dx B_ref^-1 (s = x_ref B_ref^-1);
            # in the same pass, x = s B and the largest move since the build
            Bt = ((B[0, 0], B[0, 1]), (B[1, 0], B[1, 1]))   # locals, not reloaded
            for q in range(n):
                vx, vy = _new_velocity(vel, f, q, c1, c2)
                sx, sy = to_cartesian(scale * vx, scale * vy, Brit)
                sx += s[q, 0]
                sy += s[q, 1]
                s[q, 0] = sx
                s[q, 1] = sy
                x[q, 0], x[q, 1] = to_cartesian(sx, sy, Bt)
                ux, uy = to_cartesian(sx - s_build[q, 0], sy - s_build[q, 1], Bt)
                umax2 = max(umax2, ux * ux + uy * uy)
        else:
            # no disc moves further than the whole move vector, scale |v|, plus
            # the rounding of its new position: while the running sum of those
            # bounds keeps the list valid, the exact largest displacement is
            # not needed (near a minimum, most steps)
            u_bound += scale * np.sqrt(v2) * (1.0 + 1e-12) + slack
            exact = not within_reuse_bound(u_bound * u_bound, strain, reach, skin)
            if exact:
                for q in range(n):
                    vx, vy = _new_velocity(vel, f, q, c1, c2)
                    px = x[q, 0] + scale * vx
                    py = x[q, 1] + scale * vy
                    x[q, 0] = px
                    x[q, 1] = py
                    ux = px - x_build[q, 0]
                    uy = py - x_build[q, 1]
                    umax2 = max(umax2, ux * ux + uy * uy)
                u_bound = np.sqrt(umax2)
            else:
                for q in range(n):
                    vx, vy = _new_velocity(vel, f, q, c1, c2)
                    x[q, 0] += scale * vx
                    x[q, 1] += scale * vy
        steps += 1
        if not free and not exact:
            continue                # within the bound, by the running sum
        if not within_reuse_bound(umax2, strain if not free else deformation_norm(H0_inv, B),
                                  reach, skin):
            status = LIST_EXPIRED
            break
    if not free:
        cartesian(x, Bri, s)    # B_ref = B at fixed cell
    state[0], state[1], state[2], state[3] = dt, a, nsteps, started
    return status, steps


@numba.njit(cache=True, inline="always")
def _new_velocity(vel, f, q, c1, c2):
    """FIRE's ``v <- c1 v + c2 f`` for disc ``q``, in place; its force is then
    zeroed, ready for the next step's force pass.  Returns the new velocity."""
    vx = c1 * vel[q, 0] + c2 * f[q, 0]
    vy = c1 * vel[q, 1] + c2 * f[q, 1]
    vel[q, 0] = vx
    vel[q, 1] = vy
    f[q, 0] = 0.0
    f[q, 1] = 0.0
    return vx, vy


@numba.njit(cache=True)
def _matmul_2x2(A, B):
    out = np.empty((2, 2))
    for r in range(2):
        for c in range(2):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c]
    return out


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

    Fixed pressure
    --------------
    ``pressure=p`` (2D pressure, energy per area, i.e. ``-(s_xx + s_yy)/2 * Lz``
    in ASE stress units) relaxes the cell in the plane too, minimising
    ``E + p A``: ``cell_mask = (xx, yy, xy)`` chooses which strains are free
    (``xy`` is the simple shear that changes the tilt), ``cell_factor``
    (default N, as ASE's ``UnitCellFilter``) scales the cell coordinates.  At
    convergence every disc force and every row of ``F^-T (p A I - W) /
    cell_factor`` (``W`` the virial) is below ``fmax``, so the stress is
    ``-p`` on the diagonal and 0 off it to within ``fmax * cell_factor / A``.
    The log shows the energy, not the enthalpy.

    Time steps: the defaults are ASE's (``dtmax = 1``), which is unstable for
    stiff contacts (``k = 1`` discs of unit mass: the largest vibration
    frequency is about 2) and makes FIRE restart over and over; at fixed
    pressure below about 1e-4 the cell then barely converges.
    ``FIRE(atoms, **ase_granular.jamming.fire_parameters(atoms))`` takes
    ``dt``, ``dtmax`` and ``maxstep`` from the contact stiffness (at p = 1e-5,
    N = 256: 21,000 steps, 0.1 s, instead of no convergence in 300,000).
    """

    def __init__(self, atoms, restart=None, logfile="-", trajectory=None, dt=0.1,
                 maxstep=None, dtmax=1.0, Nmin=5, finc=1.1, fdec=0.5, astart=0.1,
                 fa=0.99, a=0.1, pressure=None, cell_mask=(True, True, True),
                 cell_factor=None, **kwargs):
        if not isinstance(atoms, Atoms):
            raise TypeError("ase_granular.optimize.FIRE works on an Atoms object directly "
                            "(for filters use ase.optimize.FIRE)")
        if not isinstance(atoms.calc, GranularCalculator):
            raise TypeError("ase_granular.optimize.FIRE needs atoms.calc to be a "
                            "GranularCalculator")
        if atoms.constraints:
            raise ValueError("ase_granular.optimize.FIRE does not support constraints")
        if pressure is not None and not np.isfinite(pressure):
            raise ValueError(f"pressure must be finite, got {pressure}")
        if len(cell_mask) != 3:
            raise ValueError("cell_mask must have 3 entries: (xx, yy, xy)")
        self.dt = float(dt)
        self.maxstep = float(self.defaults["maxstep"] if maxstep is None else maxstep)
        self.dtmax, self.Nmin, self.finc, self.fdec = dtmax, Nmin, finc, fdec
        self.astart, self.fa, self.a = astart, fa, a
        self.Nsteps = 0
        self.pressure = pressure
        self.cell_mask = tuple(bool(m) for m in cell_mask)
        self.cell_factor = float(len(atoms) if cell_factor is None else cell_factor)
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
            converged = status == CONVERGED
            yield converged
            if converged or self.nsteps >= self.max_steps:
                return

    def run(self, fmax=0.05, steps=DEFAULT_MAX_STEPS):
        converged = False
        for converged in self.irun(fmax=fmax, steps=steps):
            pass
        return converged

    def _advance(self, max_steps, fmax2):
        """Compiled steps from the current state of the atoms; write the result back.

        Returns ``(status, steps taken)``.  The neighbour list is brought up to
        date first (rebuilt if the last call left it expired).
        """
        atoms = self.atoms
        calc = atoms.calc
        free = self.pressure is not None
        if free and not np.allclose(atoms.cell.array[:2, :2], self._H_ref @ self._F,
                                    rtol=1e-12, atol=0):
            raise RuntimeError("the cell was changed outside the optimiser")
        nl, geometry = calc.kernel_arguments(atoms)
        s_old, B_old = geometry.s.copy(), geometry.B.copy()
        s = s_old.copy()
        F = self._F.copy()
        B_ref = B_old @ np.linalg.inv(F)
        if self._vel_list is nl and self._vel_builds == nl.builds:
            vel = self._vel_internal       # same list, same order: no reordering
        else:
            vel = np.zeros((len(atoms), 2)) if self.vel is None else self.vel[nl.order]
        state = np.array([self.dt, self.a, self.Nsteps, float(self._started)])
        params = np.array([self.dtmax, self.Nmin, self.finc, self.fdec, self.astart,
                           self.fa, self.maxstep], dtype=float)
        cell = np.array([free, self.pressure or 0.0, self.cell_factor, *self.cell_mask],
                        dtype=float)
        status, done = _fire_steps(
            nl.pi, nl.pj, nl.image, nl.lattice_shifts, s, B_ref, F, nl.radii,
            float(calc.parameters["k"]),
            float(calc.parameters["alpha"]), nl.s_build, nl.build_cell_inv,
            nl.reach, nl.skin, vel, self.vel_cell, params, state, cell, fmax2, max_steps)
        self.dt, self.a, self.Nsteps = float(state[0]), float(state[1]), int(state[2])
        self._started = bool(state[3])
        self._vel_internal, self._vel_list, self._vel_builds = vel, nl, nl.builds
        self._vel_order = nl.order
        self._vel_stale = True
        if done:
            self._write_back(nl, s_old, B_old, s, B_ref @ F, F)
        if self.restart is not None:
            self.dump((self.vel, self.dt))
        return status, done

    def _write_back(self, nl, s_old, B_old, s_new, B_new, F):
        """New positions (and cell), each disc kept at the user's periodic image.

        ``x_old - s_old B_old`` is the lattice vector from the list's image of a
        disc to the user's; it deforms with the cell.
        """
        atoms = self.atoms
        positions = atoms.arrays["positions"]   # in place, as Atoms.set_positions does
        if self.pressure is None:
            _write_positions(positions, nl.order, s_old, B_old, s_new, B_new, np.eye(2), False)
        else:
            H_old = atoms.cell.array[:2, :2]
            H_new = self._H_ref @ F
            _write_positions(positions, nl.order, s_old, B_old, s_new, B_new,
                             np.linalg.solve(H_old, H_new), True)
            cell = atoms.cell.array.copy()
            cell[:2, :2] = H_new
            atoms.set_cell(cell)
            self._F = F


@numba.njit(cache=True)
def _write_positions(positions, order, s_old, B_old, s_new, B_new, M, free):
    """The optimiser's result into the user's positions (in place, z untouched).

    Fixed cell: ``x += (s_new - s_old) B_new``.  Free cell: ``x = s_new B_new +
    (x - s_old B_old) M``, where ``x - s_old B_old`` is the lattice vector from
    the list's image of a disc to the user's and ``M = H_old^-1 H_new`` deforms
    it with the cell.
    """
    for k in range(order.shape[0]):
        u = order[k]
        if free:
            lx, ly = to_cartesian(s_old[k, 0], s_old[k, 1], B_old)
            ix, iy = to_cartesian(positions[u, 0] - lx, positions[u, 1] - ly, M)
            nx, ny = to_cartesian(s_new[k, 0], s_new[k, 1], B_new)
            positions[u, 0] = nx + ix
            positions[u, 1] = ny + iy
        else:
            dx, dy = to_cartesian(s_new[k, 0] - s_old[k, 0], s_new[k, 1] - s_old[k, 1], B_new)
            positions[u, 0] += dx
            positions[u, 1] += dy

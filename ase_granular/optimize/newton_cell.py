"""Newton's steps of the cell at fixed pressure: :class:`CellSteps`, a mix-in of
:class:`~ase_granular.optimize.newton.Newton`.

The step itself is :mod:`~ase_granular.optimize.cellstep`'s (pure functions);
here it is applied to the atoms, backtracked on the enthalpy ``E + p A``, and
watched: where no step decreases the enthalpy, or the cell's generalised
force stops halving, FIRE at fixed pressure (discs and cell) takes over
towards a goal (``docs/theory.md``, "Fixed pressure: the cell step").
"""
import numpy as np

from ..analysis import contact_network
from ..backbone import rattlers
from ..cell import thickness
from ..elasticity import nonaffine_response
from .cellstep import cell_force, cell_strain, enthalpy_change, enthalpy_slope, \
    sufficient_decrease

_EPS = float(np.finfo(float).eps)

#: cell steps in a row in which the cell's generalised force may fail to halve before
#: FIRE at fixed pressure takes over (the cell's iteration has stalled)
CELL_PATIENCE = 10
#: halvings of a cell step, at most, before it has failed (and FIRE at fixed pressure
#: takes over)
CELL_HALVINGS = 20


class CellSteps:
    """The fixed-pressure part of :class:`~ase_granular.optimize.newton.Newton` (its
    options ``pressure``, ``cell_mask``, ``cell_factor``, ``max_strain_step``, ``c1``;
    its ``_evaluate``, ``_residual``, ``_response_solve``, ``_fail``, ``_fire``,
    ``_set_goal``)."""

    def _cell_residual(self):
        """The generalised force on the cell and its largest row
        (:func:`~ase_granular.optimize.cellstep.cell_force`)."""
        atoms = self.atoms
        sigma = atoms.get_stress(voigt=True) * thickness(atoms.cell.array)   # per area
        area = abs(np.linalg.det(atoms.cell.array[:2, :2]))
        return cell_force(sigma[[0, 1, 5]], area, self.pressure, self.cell_mask,
                          self.cell_factor)

    def _cell_stalled(self):
        """Whether the cell's iteration has stalled: its generalised force has not halved
        in more than ``CELL_PATIENCE`` cell steps (checked before each cell step)."""
        worst = self._cell_residual()[1]
        reference, since = self._cell_watch
        if reference is None or worst < 0.5 * reference:
            self._cell_watch = (worst, 0)
            return False
        self._cell_watch = (reference, since + 1)
        return since + 1 > CELL_PATIENCE

    def _cell_step(self):
        """One Newton step of the cell on the relaxed enthalpy ``E + p A``
        (:mod:`~ase_granular.optimize.cellstep`), the discs following with the
        backbone's non-affine response (the solves use the kept factor),
        backtracked (``t = 1, 1/2, ...``) until the enthalpy decreases enough
        (:func:`~ase_granular.optimize.cellstep.sufficient_decrease`).  True if
        the cell moved; False (atoms and cell as they were) if no step did."""
        atoms = self.atoms
        n = len(atoms)
        self.n_cell_steps += 1
        self._previous_norm = None
        keep = ~rattlers(atoms.calc.pair_view(atoms))
        cell = atoms.cell.array.copy()
        area = abs(np.linalg.det(cell[:2, :2]))
        response = nonaffine_response(atoms, np.eye(3), keep,
                                      self._response_solve(keep, rtol=1e-8))
        responses = np.zeros((3, n, 2))            # -A_B^-1 Xi, one unit strain a row
        responses[:, keep] = np.moveaxis(response.u, 2, 0)
        g, _ = self._cell_residual()
        strain, compression = cell_strain(
            response.born - response.relaxation(), g, area, self.pressure, self.cell_mask,
            self.cell_factor, self.max_strain_step, self._compression)
        energy, forces = self._evaluate()
        nonaffine = np.einsum("c,cqa->qa", strain, responses)
        slope = enthalpy_slope(g, strain, forces, nonaffine, self.cell_factor)
        noise = self._enthalpy_noise(energy, area)
        positions = atoms.arrays["positions"]
        start = positions[:, :2].copy()
        t = 1.0
        for _ in range(CELL_HALVINGS):
            e = t * strain
            deformation = np.array([[1.0 + e[0], 0.0], [e[2], 1.0 + e[1]]])
            trial = cell.copy()
            trial[:2, :2] = cell[:2, :2] @ deformation
            atoms.set_cell(trial, scale_atoms=False)
            positions[:, :2] = start @ deformation + t * nonaffine
            change = enthalpy_change(self._evaluate()[0] - energy, self.pressure, area, e)
            if sufficient_decrease(change, t * slope, self.c1, noise):
                self._compression = t * compression
                self.solver.stale()
                self._predicted = True
                return True
            t *= 0.5
        atoms.set_cell(cell, scale_atoms=False)
        positions[:, :2] = start
        self._compression = 0.0
        return False

    def _enthalpy_noise(self, energy, area):
        """The rounding of a difference of enthalpies: ten ulps of ``|E| + |p| A`` and
        of each contact's energy, formed from coordinates of the packing's size
        (``docs/theory.md``, "The precision floor")."""
        atoms = self.atoms
        network = contact_network(atoms)
        reach = float(np.abs(atoms.positions[:, :2]).max(initial=0.0)) + \
            float(atoms.calc.pair_view(atoms).radius_n.max(initial=0.0))
        total = float(np.sum(network.force)) if len(network) else 0.0
        return 10.0 * _EPS * (abs(energy) + abs(self.pressure) * area + reach * total)

    def _fire_with_cell(self, reason):
        """The cell's step failed or stalled: FIRE at fixed pressure (discs and cell) until
        the forces and the cell's force are below a fraction of the worst now (a tenth, a
        hundredth after a second failure in the run, ...), then Newton again."""
        self._fail(reason)
        goal = self._fallback.factor * self._residual()
        self._fallback = self._fallback._replace(factor=0.1 * self._fallback.factor)
        self._set_goal(max(goal, self.fmax or 0.0), cell=True)
        self._compression = 0.0
        self._fire()

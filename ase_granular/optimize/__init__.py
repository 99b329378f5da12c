"""Optimisers for discs under GranularCalculator, one room each, as ``ase.optimize`` has them.

- :mod:`~ase_granular.optimize.fire`: the compiled FIRE (fixed cell, or fixed
  pressure with the cell free) and its parameters; at fixed cell it also moves
  positions in double-double, one calculator call a step; its compiled loops
  (serial and threaded) in :mod:`~ase_granular.optimize.fire_loops`, the step
  they share in :mod:`~ase_granular.optimize.fire_step`;
- :mod:`~ase_granular.optimize.newton`: Newton's method on the exact Hessian,
  globalised by a line search, with a FIRE fallback (its options, checked, in
  :mod:`~ase_granular.optimize.newton_options`);
- :mod:`~ase_granular.optimize.linesearch`: that line search (strong Wolfe),
  a pure function of the caller's probe of the line;
- :mod:`~ase_granular.optimize.cellstep`: its cell step at fixed pressure, on
  the relaxed enthalpy (pure functions);
- :mod:`~ase_granular.optimize.precon`: a contact-network preconditioner for
  ASE's preconditioned optimisers;
- :mod:`~ase_granular.optimize.relaxation`: :func:`relax`, at fixed cell with any of them;
- :mod:`~ase_granular.optimize.refine`: :func:`refine`, Newton with the positions in
  double-double (their low parts in ``atoms.arrays["positions_lo"]``), for force
  balance below the double floor, at fixed cell or with the cell free at a fixed
  pressure (its low parts in ``atoms.info["cell_lo"]``) (a function, not an
  ``Optimizer``: it moves both parts, which ASE's optimisers do not);
- :mod:`~ase_granular.optimize.protocol`: what a workflow may ask of an
  optimiser beyond ASE's ``Optimizer`` (FIRE-like time steps, a shear
  predictor, counters), declared by each optimiser class.

Every optimiser here but :func:`refine` is an ``ase.optimize.Optimizer``.
"""
from .fire import FIRE, CellParameters, FireParameters, FireState, fire_parameters
from .protocol import Capabilities, Counters, GranularOptimizer, capabilities
from .newton import Newton, NewtonOptions
from .precon import ContactPrecon
from .relaxation import ADAPT_EVERY, relax
from .refine import Refinement, refine

__all__ = ["FIRE", "Newton", "ContactPrecon", "relax", "fire_parameters", "FireParameters",
           "FireState", "CellParameters", "NewtonOptions", "ADAPT_EVERY", "Capabilities",
           "Counters", "GranularOptimizer", "capabilities", "refine", "Refinement"]

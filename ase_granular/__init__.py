"""ase-granular: an ASE calculator for 2D soft discs on sheared periodic cells.

The top level holds the calculator, the packing generator and the main
workflows; everything else lives in namespaces, one module a room, in layers
(data flows one way: Atoms -> cell -> neighbour list -> pair view -> kernel
-> results):

- the ASE face: :mod:`~ase_granular.calculator`;
- the core: :mod:`~ase_granular.neighbours` (matscipy list, its cache and
  reuse bound, the pair view), :mod:`~ase_granular.cell` (2D cell geometry),
  :mod:`~ase_granular.contact` (the contact law and test),
  :mod:`~ase_granular.kernels` (compiled pair kernels);
- minimisers: :mod:`~ase_granular.optimize` (compiled FIRE, relaxation) and
  :mod:`~ase_granular.newton` (Newton on the exact Hessian, fixed cell);
- workflows: :mod:`~ase_granular.packing`, :mod:`~ase_granular.jamming`,
  :mod:`~ase_granular.shear`;
- analysis: :mod:`~ase_granular.analysis`, :mod:`~ase_granular.hessian`,
  :mod:`~ase_granular.modes`, :mod:`~ase_granular.elasticity`;
- IO and ensembles: :mod:`~ase_granular.io`, :mod:`~ase_granular.progress`,
  :mod:`~ase_granular.ensemble` (Dask, optional), :mod:`~ase_granular.cli`,
  :mod:`~ase_granular.plotting` (matplotlib, optional).
"""
from . import analysis, cell, contact, elasticity, hessian, io, jamming, kernels, modes, \
    neighbours, newton, optimize, packing, shear
from .calculator import GranularCalculator
from .elasticity import ElasticConstants, NotRelaxed, UnstablePacking, elastic_constants
from .jamming import jam, jamming_scaling, pressure_series
from .modes import density_of_states, vibrational_modes
from .optimize import relax
from .packing import random_packing
from .shear import first_contact_change, quasistatic_shear

__all__ = ["GranularCalculator", "random_packing",
           "jam", "jamming_scaling", "pressure_series", "relax",
           "quasistatic_shear", "first_contact_change",
           "elastic_constants", "ElasticConstants", "NotRelaxed", "UnstablePacking",
           "vibrational_modes", "density_of_states",
           "analysis", "cell", "contact", "elasticity", "hessian", "io", "jamming", "kernels",
           "modes", "neighbours", "newton", "optimize", "packing", "shear"]
__version__ = "0.1.0"

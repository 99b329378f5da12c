"""ase-granular: an ASE calculator for 2D soft discs on sheared periodic cells.

Rooms: the ASE face (``calculator``), 2D cell checks and tilt reduction
(``cell``), the neighbour list and its reuse bound (``neighbours``), the
compiled kernels (``kernels``), then workflows on top: ``packing``,
``optimize`` (compiled FIRE), ``jamming``, ``shear``, ``analysis``, ``io``,
``hessian`` and ``elasticity``, ``ensemble`` (Dask, optional), ``plotting``
(matplotlib, optional).
"""
from .analysis import (contact_network, contact_stress, coordination, find_rattlers,
                       packing_fraction, packing_summary, pressure, rattlers, shear_stress)
from .calculator import GranularCalculator
from .elasticity import ElasticConstants, elastic_constants
from .hessian import density_of_states, hessian_matrix, vibrational_modes
from .io import ProgressBar, RecordWriter, read_packing, read_records, write_packing
from .jamming import jam, jamming_scaling, pressure_series, relax
from .packing import random_packing
from .shear import apply_shear, first_contact_change, quasistatic_shear

__all__ = ["GranularCalculator", "random_packing",
           "contact_network", "contact_stress", "coordination", "find_rattlers",
           "packing_fraction", "packing_summary", "pressure", "rattlers", "shear_stress",
           "ProgressBar", "RecordWriter", "read_packing", "read_records", "write_packing",
           "jam", "jamming_scaling", "pressure_series", "relax",
           "apply_shear", "first_contact_change", "quasistatic_shear",
           "hessian_matrix", "vibrational_modes", "density_of_states",
           "elastic_constants", "ElasticConstants"]
__version__ = "0.1.0"

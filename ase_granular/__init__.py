"""ase-granular: an ASE calculator for 2D soft discs on sheared periodic cells.

The top level holds the calculator, the packing generator and the main
workflows; everything else lives in namespaces, one module a room, in layers
(data flows one way: Atoms -> cell -> neighbour list -> pair view -> kernel
-> results):

- the ASE face: :mod:`~ase_granular.calculator`, :mod:`~ase_granular.ase_plugin`;
- the core: :mod:`~ase_granular.neighbours` (matscipy list, its cache and
  reuse bound, the pair view; :mod:`~ase_granular.placement` puts the discs in
  its cell), :mod:`~ase_granular.cell` (2D cell geometry),
  :mod:`~ase_granular.contact` (the contact law and test),
  :mod:`~ase_granular.kernels` (compiled pair kernels, serial and threaded),
  :mod:`~ase_granular.threads` (how many threads one packing's kernels use, and
  how a list is split among them), :mod:`~ase_granular.jit` (the numba
  decorators), :mod:`~ase_granular.interrupts` (Ctrl-C around them),
  :mod:`~ase_granular.linalg` (one factorisation with its inertia, one CG, the
  pinned solve; :mod:`~ase_granular.ldl` its compiled kernels);
- optimisers: :mod:`~ase_granular.optimize` (a subpackage, as ``ase.optimize``:
  the compiled FIRE, Newton on the exact Hessian, a preconditioner for ASE's
  optimisers, relaxation);
- workflows: :mod:`~ase_granular.packing`, :mod:`~ase_granular.jamming`,
  :mod:`~ase_granular.shear`, :mod:`~ase_granular.cycles` (cyclic shear,
  limit cycles);
- analysis: :mod:`~ase_granular.analysis`, :mod:`~ase_granular.hessian`,
  :mod:`~ase_granular.modes`, :mod:`~ase_granular.elasticity`,
  :mod:`~ase_granular.certificate`, :mod:`~ase_granular.statistics` (force and
  gap distributions, bucklers apart);
- IO and sweeps: :mod:`~ase_granular.io`, :mod:`~ase_granular.jambashbulk`,
  :mod:`~ase_granular.progress`,
  :mod:`~ase_granular.sweep` (a subpackage: sweeps of tasks and their
  stores, on Dask, optional), :mod:`~ase_granular.cli`,
  :mod:`~ase_granular.plotting` (matplotlib, optional).

Names and namespaces are imported on first access (PEP 562): ASE imports
:mod:`~ase_granular.ase_plugin` whenever ``ase.io`` is imported, and that
must not cost every ASE user numba, scipy and matscipy.
"""
from importlib import import_module as _import_module
from importlib.util import find_spec as _find_spec

#: the top-level names, and the module each comes from
_NAMES = {
    "GranularCalculator": "calculator",
    "random_packing": "packing",
    "jam": "jamming", "jamming_scaling": "jamming", "pressure_series": "jamming",
    "relax": "optimize",
    "quasistatic_shear": "shear", "first_contact_change": "shear",
    "cyclic_shear": "cycles", "amplitude_sweep": "cycles",
    "elastic_constants": "elasticity", "ElasticConstants": "elasticity",
    "certify": "certificate", "Certificate": "certificate",
    "NotRelaxed": "elasticity", "UnstablePacking": "elasticity",
    "vibrational_modes": "modes", "density_of_states": "modes",
    "participation_ratio": "modes", "modes_below": "modes", "crossover_frequency": "modes",
    "forces_and_gaps": "statistics", "fit_exponents": "statistics",
    "set_threads": "threads", "get_threads": "threads",
}
_NAMESPACES = ("analysis", "cell", "certificate", "contact", "cycles", "elasticity", "hessian",
               "io",
               "jambashbulk",
               "jamming", "kernels", "linalg", "modes", "neighbours", "optimize", "packing",
               "placement", "shear", "statistics", "sweep", "threads")

__all__ = list(_NAMES) + list(_NAMESPACES)
__version__ = "0.1.0"


def __getattr__(name):
    if name in _NAMES:
        value = getattr(_import_module(f".{_NAMES[name]}", __name__), name)
    elif name in _NAMESPACES or (not name.startswith("_") and
                                 _find_spec(f".{name}", __name__) is not None):
        value = _import_module(f".{name}", __name__)    # any module of the package
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value          # once: later accesses are plain attribute lookups
    return value


def __dir__():
    """The public names: the top level, the namespaces and the modules already imported."""
    return sorted(name for name in set(globals()) | set(__all__) if not name.startswith("_")
                  or name in ("__version__", "__all__"))

"""What a workflow may ask of an optimiser: the package's optimiser protocol.

Every optimiser is an ``ase.optimize.Optimizer`` (``Optimizer(atoms,
logfile=None, **kwargs)``, ``run(fmax, steps) -> bool``, ``nsteps``).  The
workflows (:func:`~ase_granular.optimize.relax`, :func:`~ase_granular.jam`,
:func:`~ase_granular.quasistatic_shear`) ask three things more, which an
optimiser class *declares* (none is sniffed from its signature or methods):

- ``fire_like``: it takes FIRE's time steps (``dt``, ``dtmax``, ``maxstep``)
  as keywords, so :func:`~ase_granular.optimize.relax` may choose them with
  :func:`~ase_granular.optimize.fire_parameters` and renew them as the
  contacts soften;
- ``predicts``: it has ``shear_predictor(strain, reference_cell)``, the
  linear-response prediction of a strain increment, so one optimiser is kept
  over a whole quasistatic shear run;
- ``counters()``: its work so far, as :class:`Counters`.

The package's optimisers declare them as :class:`GranularOptimizer`, a
mix-in with the defaults.  For any other class :func:`capabilities` answers
from ASE's hierarchy: ``ase.optimize.FIRE`` and ``FIRE2`` (and their
subclasses) are FIRE-like, and nothing else predicts.
"""
from typing import NamedTuple

from ase.optimize import FIRE as AseFIRE
from ase.optimize.optimize import DEFAULT_MAX_STEPS

from ..interrupts import safe_interrupts

try:                                    # ASE >= 3.23
    from ase.optimize import FIRE2 as AseFIRE2
    _ASE_FIRE_LIKE = (AseFIRE, AseFIRE2)
except ImportError:                     # pragma: no cover - older ASE
    _ASE_FIRE_LIKE = (AseFIRE,)


def require_plain_atoms(atoms, name, ase_alternative):
    """Refuse a filter (or anything but an Atoms) given to the package optimiser ``name``.

    The package's optimisers move the cell themselves (``pressure=``), so a
    cell filter's job is theirs; the message says so and names the ASE
    optimiser that takes filters.
    """
    from ase import Atoms
    if not isinstance(atoms, Atoms):
        raise TypeError(f"ase_granular.optimize.{name} works on an Atoms object directly, "
                        f"not on a {type(atoms).__name__}: to relax at a 2D pressure p with "
                        f"the cell free use {name}(atoms, pressure=p) (cell_mask= fixes "
                        f"parts of the cell); to drive an ASE filter use {ase_alternative}")


class Counters(NamedTuple):
    """An optimiser's work so far: steps, energy and force evaluations, solves with a
    factor (0 for first-order methods), and fallback runs (another method took over)."""

    steps: int
    force_evaluations: int
    solves: int
    fallbacks: int


class Capabilities(NamedTuple):
    """What an optimiser class declares (module docstring)."""

    fire_like: bool
    predicts: bool


class GranularOptimizer:
    """Mix-in of the package's optimisers: the protocol's declarations, with defaults.

    ``counters()`` defaults to ``nsteps`` steps, ``nsteps + 1`` evaluations
    (one a step, and the first), no solves and no fallbacks.  ``run`` is
    ASE's, under the package's Ctrl-C policy
    (:class:`~ase_granular.interrupts.safe_interrupts`: a clean
    KeyboardInterrupt out of compiled code).
    """

    fire_like = False
    predicts = False

    def run(self, fmax=0.05, steps=DEFAULT_MAX_STEPS):
        converged = False
        with safe_interrupts():
            for converged in self.irun(fmax=fmax, steps=steps):
                pass
        return converged

    def counters(self):
        return Counters(steps=int(self.nsteps), force_evaluations=int(self.nsteps) + 1,
                        solves=0, fallbacks=0)


def capabilities(optimizer):
    """The :class:`Capabilities` of an optimiser class (or instance)."""
    cls = optimizer if isinstance(optimizer, type) else type(optimizer)
    if issubclass(cls, GranularOptimizer):
        return Capabilities(fire_like=bool(cls.fire_like), predicts=bool(cls.predicts))
    return Capabilities(fire_like=issubclass(cls, _ASE_FIRE_LIKE), predicts=False)


def refuse_low_parts(atoms, who):
    """ValueError if ``atoms`` carries low parts of its positions (``positions_lo``) or of
    its cell (``atoms.info["cell_lo"]``).

    Newton, and FIRE at fixed pressure, move the positions in double: the low
    parts would stay behind, no longer the low parts of anything (and the
    calculator refuses them once they exceed half an ulp of the moved
    positions).  FIRE at fixed cell moves both parts.
    """
    if "positions_lo" in atoms.arrays or "cell_lo" in atoms.info:
        raise ValueError(f"{who} moves the positions in double, which would leave the low "
                         "parts (atoms.arrays['positions_lo'], atoms.info['cell_lo']) "
                         "behind: relax with "
                         "ase_granular.optimize.refine or FIRE at fixed cell (or jam(..., "
                         "precision='double-double')), or drop the low parts first: "
                         "ase_granular.extended.drop_low_parts(atoms)")

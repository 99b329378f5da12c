"""Athermal quasistatic shear (AQS), simple or pure, at fixed volume or pressure (layer: workflows).

Simple shear of strain ``gamma`` maps ``x -> x + gamma * y``: the cell
``[[L, 0, 0], [e0 L, H, 0], [0, 0, Lz]]`` becomes
``[[L, 0, 0], [e0 L + gamma H, H, 0], [0, 0, Lz]]`` and every position moves
affinely with it (``atoms.set_cell(..., scale_atoms=True)``); pure shear maps
the reference cell by ``diag(exp(gamma/2), exp(-gamma/2))`` (x extended, the
area kept exactly; :func:`ase_granular.cell.sheared_cell`).  After each
strain increment the energy is minimised at fixed cell (``ensemble="volume"``),
or the enthalpy ``E + p A`` with the cell's size free (``ensemble="pressure"``:
simple shear relaxes the x and y stretches with the tilt imposed, pure shear the
dilation alone); the imposed strain is then measured by
:func:`ase_granular.cell.cell_shear`, which the relaxation leaves unchanged
(``docs/workflows.md``, "Shear modes and ensembles").  The tilt grows
without bound; the calculator reduces the lattice, and the positions are
wrapped into the box-flipped cell after each step (a lattice translation of
each disc, the same physical state) so coordinates stay bounded.

Contact changes are counted in the mechanical network, i.e. between
non-rattlers (as in van Deen et al., PRE 90, 020202, 2014): rattlers carry
forces below the relaxation tolerance and their contacts are noise.
"""
import numbers

import numpy as np
from ase import Atoms


from .analysis import (contact_network, mean_diameter, packing_summary, pressure,
                       pure_shear_stress_from_stress, rattlers, shear_stress_from_stress)
from .cell import apply_shear, cell_shear, check_shear_mode, thickness, \
    wrap_positions
from .extended import restore, snapshot
from .interrupts import guarded
from .io import RecordWriter
from .jamming import FORCE_TOLERANCE
from .optimize import FIRE, Newton, fire_parameters, relax
from .optimize.cellstep import DILATION_ONLY
from .optimize.protocol import capabilities, refuse_low_parts
from .progress import ProgressBar


def stable_pairs(network):
    """Contacting pairs ``(i, j)`` between non-rattlers (the mechanical network)."""
    rattler = rattlers(network)
    keep = ~rattler[network.i] & ~rattler[network.j]
    return set(zip(network.i[keep].tolist(), network.j[keep].tolist()))


def default_fmax(atoms, ftol=FORCE_TOLERANCE):
    """Relaxation tolerance ``ftol * p * dbar`` (energy / length) at the current pressure."""
    p = pressure(atoms)
    if not p > 0.0:
        raise ValueError(f"the packing has pressure {p:.3g}: pass fmax explicitly")
    return ftol * p * mean_diameter(atoms)


# ------------------------------------------------------------------ modes and ensembles
#: the ensembles: the cell's size fixed (volume) or free at a fixed 2D pressure
ENSEMBLES = ("volume", "pressure")

#: the cell strains relaxed at fixed pressure, by mode (FIRE's and Newton's ``cell_mask``):
#: simple shear its x and y stretches (the tilt imposed), pure shear its dilation alone
PRESSURE_CELL_MASKS = {"simple": (True, True, False), "pure": DILATION_ONLY}


def check_shear_arguments(mode="simple", ensemble="volume", pressure=None, optimizer=None,
                          optimizer_kwargs=None):
    """Refuse, before any work, the shear modes and ensembles :func:`quasistatic_shear` and
    :func:`first_contact_change` refuse: ValueError (TypeError for a pressure that is
    not a number) naming the problem and the fix.

    ``mode`` one of :data:`~ase_granular.cell.SHEAR_MODES`, ``ensemble`` one of
    :data:`ENSEMBLES`; ``pressure`` only with ``ensemble="pressure"``, and then
    positive and finite (or None: the packing's own); at fixed pressure the
    optimiser must move the cell itself (the package's FIRE or Newton, which the
    workflow gives ``pressure`` and ``cell_mask``, so ``optimizer_kwargs`` may not).
    """
    check_shear_mode(mode)
    if not isinstance(ensemble, str) or ensemble not in ENSEMBLES:
        raise ValueError(f"ensemble must be one of {ENSEMBLES} (the cell's size fixed, or "
                         f"free at a fixed 2D pressure), got {ensemble!r}")
    if pressure is not None:
        if ensemble == "volume":
            raise ValueError(f"pressure={pressure!r} was given with ensemble='volume', where "
                             "the cell is fixed and the pressure is measured, not imposed: "
                             "pass ensemble='pressure' to shear at that pressure, or drop "
                             "pressure")
        if isinstance(pressure, (bool, np.bool_)) or not isinstance(pressure, numbers.Real):
            raise TypeError(f"pressure must be a real number (2D pressure, energy per area) "
                            f"or None, got {pressure!r}")
        if not 0.0 < pressure < np.inf:
            raise ValueError(f"pressure must be positive and finite at fixed pressure (2D, "
                             f"energy per area), got {pressure!r}; or None for the packing's "
                             "own")
    if ensemble == "pressure":
        if optimizer is not None and not (isinstance(optimizer, type)
                                          and issubclass(optimizer, (FIRE, Newton))):
            raise ValueError(f"ensemble='pressure' relaxes the cell too, which "
                             f"ase_granular.optimize.FIRE and Newton do: got optimizer="
                             f"{optimizer!r}; pass one of them (or None, FIRE)")
        clash = sorted({"pressure", "cell_mask"} & set(optimizer_kwargs or {}))
        if clash:
            raise ValueError(f"optimizer_kwargs sets {', '.join(clash)}, which "
                             "ensemble='pressure' sets itself: give the pressure as "
                             "pressure=, and leave the cell's constraint to the mode")


class Straining:
    """How one run strains and relaxes: the reference cell, the mode and the ensemble.

    The one quasistatic step of the package's shear protocols
    (:func:`quasistatic_shear`, :func:`first_contact_change` and
    :func:`ase_granular.cycles.cyclic_shear`): :meth:`strain` sets the strain
    from the reference cell (at fixed pressure keeping the relaxed size and
    aspect), :meth:`relax` relaxes in the ensemble, :meth:`step` does both and
    wraps the discs.  Built by :meth:`for_run` from a run's arguments.
    """

    @classmethod
    def for_run(cls, atoms, mode="simple", ensemble="volume", pressure=None, fmax=None,
                optimizer=None, optimizer_kwargs=None, steps=1_000_000):
        """The arguments checked (:func:`check_shear_arguments`) and the target pressure
        and force tolerance filled in (:func:`target_and_fmax`); the reference cell is
        ``atoms``' cell now.  Shear moves the discs and the cell in double, so a
        packing with low parts (double-double) is refused: shear in double-double is
        not built."""
        check_shear_arguments(mode, ensemble, pressure, optimizer, optimizer_kwargs)
        refuse_low_parts(atoms, "shearing (quasistatic_shear, cyclic_shear)")
        target, fmax = target_and_fmax(atoms, ensemble, pressure, fmax)
        return cls(atoms, mode, ensemble, target, fmax, optimizer, optimizer_kwargs, steps)

    def __init__(self, atoms, mode, ensemble, target, fmax, optimizer, optimizer_kwargs, steps):
        self.reference = atoms.cell.array.copy()
        self.mode, self.ensemble, self.target, self.fmax = mode, ensemble, target, fmax
        self.optimizer, self.optimizer_kwargs, self.steps = optimizer, optimizer_kwargs, steps

    @property
    def cell_kwargs(self):
        """The optimiser's options at fixed pressure ({} at fixed volume)."""
        if self.ensemble == "volume":
            return {}
        return {"pressure": self.target, "cell_mask": PRESSURE_CELL_MASKS[self.mode]}

    def stretch(self, atoms):
        """The cell's relaxed size (and aspect) to keep as the strain changes (None at
        fixed volume): :func:`~ase_granular.cell.cell_shear`'s stretch."""
        if self.ensemble == "volume":
            return None
        return cell_shear(atoms.cell.array, self.reference, self.mode)[1]

    def strain(self, atoms, strain):
        """Set the cell to ``strain`` from the reference, the current size kept."""
        apply_shear(atoms, strain, self.reference, self.mode, self.stretch(atoms))

    def relax(self, atoms):
        """Relax at fixed cell or at fixed pressure; return the optimiser's steps and the
        record's counts (``force_evaluations``, ``solves``, ``method``)."""
        optimizer = self.optimizer
        name = "fire" if optimizer is None else getattr(optimizer, "__name__", "optimizer")
        if self.ensemble == "volume":
            n_steps = relax(atoms, self.fmax, optimizer=optimizer,
                            optimizer_kwargs=self.optimizer_kwargs, steps=self.steps)
            return n_steps, {"force_evaluations": n_steps + 1, "solves": 0, "method": name}
        optimizer = FIRE if optimizer is None else optimizer
        kwargs = self.optimizer_kwargs
        if kwargs is None:
            kwargs = fire_parameters(atoms) if capabilities(optimizer).fire_like else {}
        opt = optimizer(atoms, logfile=None, **self.cell_kwargs, **kwargs)
        if not opt.run(fmax=self.fmax, steps=self.steps):
            raise RuntimeError(f"{optimizer.__name__} at fixed pressure {self.target:.4g} did "
                               f"not reach fmax={self.fmax:.3g} in {self.steps} steps")
        counts = opt.counters()
        method = name if counts.fallbacks == 0 else f"{name.lower()}+fire"
        return int(counts.steps), {"force_evaluations": counts.force_evaluations,
                                   "solves": counts.solves, "method": method}

    def step(self, atoms, strain):
        """Set ``strain`` (None: keep the cell), relax, wrap the discs; :meth:`relax`'s
        ``(steps, counts)``."""
        if strain is not None:
            self.strain(atoms, strain)
        out = self.relax(atoms)
        wrap_positions(atoms)
        return out

    def shear_stress(self, atoms):
        """The mode's shear stress (2D, energy / area): ``sigma_xy`` in simple shear,
        ``(sigma_xx - sigma_yy) / 2`` in pure shear."""
        stress, lz = atoms.get_stress(), thickness(atoms.cell.array)
        if self.mode == "pure":
            return pure_shear_stress_from_stress(stress, lz)
        return shear_stress_from_stress(stress, lz)

    def record(self, atoms, network):
        """:func:`~ase_granular.analysis.packing_summary` with the mode's shear stress, the
        mode, the ensemble and at fixed pressure ``mu``."""
        record = packing_summary(atoms, network)
        if self.mode == "pure":
            record["shear_stress"] = pure_shear_stress_from_stress(
                atoms.get_stress(), thickness(atoms.cell.array))
        return record

    def labels(self, record):
        out = {"mode": self.mode, "ensemble": self.ensemble}
        if self.ensemble == "pressure":
            out["mu"] = record["shear_stress"] / record["pressure"]
        return out


def target_and_fmax(atoms, ensemble, pressure, fmax):
    """The fixed pressure (None at fixed volume; default the packing's own) and the force
    tolerance (default :func:`default_fmax`, at fixed pressure of the target)."""
    target = None
    if ensemble == "pressure":
        target = float(pressure) if pressure is not None else _own_pressure(atoms)
    if fmax is None:
        fmax = default_fmax(atoms) if target is None else \
            FORCE_TOLERANCE * target * mean_diameter(atoms)
    return target, fmax


def _own_pressure(atoms):
    p = pressure(atoms)
    if not 0.0 < p < np.inf:
        raise ValueError(f"the packing has pressure {p:.3g}, so ensemble='pressure' has no "
                         "pressure of its own to keep: pass pressure= (positive)")
    return p


# ------------------------------------------------------------------ AQS
@guarded
def quasistatic_shear(atoms: Atoms, max_strain: float, strain_step: float, *,
                      mode: str = "simple", ensemble: str = "volume",
                      pressure: float | None = None,
                      fmax: float | None = None, optimizer=None, optimizer_kwargs=None,
                      records=None, progress: bool = True, callback=None,
                      steps: int = 1_000_000) -> list:
    """Shear ``atoms`` quasistatically to ``max_strain`` in increments of ``strain_step``.

    Each step sets the strain affinely (:func:`ase_granular.cell.apply_shear`:
    simple shear through the cell tilt, or pure shear along the axes) and
    relaxes: at fixed cell until every force is below ``fmax``
    (``ensemble="volume"``), or at the fixed 2D pressure ``pressure`` with the
    cell's size free (``ensemble="pressure"``; module docstring).  The initial
    state is relaxed first (in the ensemble) and recorded as step 0.

    Parameters
    ----------
    atoms : ase.Atoms
        A packing with a GranularCalculator; left at ``max_strain``.
    max_strain, strain_step : float
        Final shear strain (>= 0) and increment (> 0).
    mode : {"simple", "pure"}
        Simple shear ``x -> x + gamma y`` (shear stress ``sigma_xy``) or pure
        shear ``diag(exp(gamma/2), exp(-gamma/2))`` of the reference cell (shear
        stress ``(sigma_xx - sigma_yy) / 2``).
    ensemble : {"volume", "pressure"}
        The cell's size fixed, or free at the fixed 2D pressure ``pressure``:
        simple shear then relaxes the cell's x and y stretches (the tilt
        imposed), pure shear its dilation only (the axis ratio imposed).
    pressure : float, optional
        The 2D pressure (energy per area) of ``ensemble="pressure"``; default
        the packing's pressure at the call.  Refused with ``ensemble="volume"``.
    fmax : float, optional
        Force tolerance (energy / length); default :func:`default_fmax` of the
        initial state (at fixed pressure, of the target pressure).
    optimizer, optimizer_kwargs
        As in :func:`ase_granular.optimize.relax`; at fixed pressure the
        package's FIRE (default) or Newton, which the workflow gives
        ``pressure`` and ``cell_mask``.
    records : str or os.PathLike, optional
        A ``.csv`` or ``.jsonl`` file that receives each record as soon as it
        is computed.  It is created (missing parent folders too) before the
        first relaxation, so a path that cannot be written fails at once.
    progress : bool
        A progress bar on stderr.
    callback : callable, optional
        ``callback(record, atoms)`` after every step.
    steps : int
        Most optimiser steps per relaxation.

    Returns
    -------
    list of dict
        One record per step (below).

    Notes
    -----
    Records: ``step``,
    ``strain`` (from the initial cell, as :func:`ase_granular.cell.cell_shear`
    measures it), ``shear_stress`` (the mode's) and ``pressure``
    (2D, energy / area, from ``atoms.get_stress()``), ``energy``, ``phi``,
    ``energy_per_disc``, ``n_contacts``, ``Z``,
    ``Z_stable``, ``n_rattlers``, ``fmax`` (largest residual force),
    ``contacts_made`` and ``contacts_broken`` (changes of the non-rattler
    contact set since the previous step), ``optimizer_steps``,
    ``force_evaluations`` (FIRE: its steps + 1, as the peer workflows count;
    Newton: its calls of the calculator, FIRE fallbacks included), ``solves``
    (triangular solves with a factor) and ``method`` (``"fire"``, ``"newton"``,
    ``"newton+fire"`` when Newton fell back to FIRE in that step, or the
    optimiser's name), ``mode`` and ``ensemble``, and at fixed pressure ``mu``
    (``shear_stress / pressure``, the macroscopic friction).

    With ``optimizer=ase_granular.optimize.Newton`` (any optimiser class that
    predicts, :mod:`ase_granular.optimize.protocol`) one optimiser is kept over the whole run, and each
    increment starts from the affine strain plus the backbone's non-affine
    linear response (:meth:`~ase_granular.optimize.newton.Newton.shear_predictor`)
    before Newton corrects it (at fixed pressure, the cell too).  The default stays the package
    FIRE (the measured comparison, and why: ``docs/performance.md``).
    """
    check_strain_grid(max_strain, strain_step)
    how = Straining.for_run(atoms, mode, ensemble, pressure, fmax, optimizer, optimizer_kwargs,
                            steps)
    reference, fmax = how.reference, how.fmax
    strains = _strain_grid(max_strain, strain_step)
    writer = RecordWriter(records) if records is not None else None
    bar = ProgressBar(len(strains), label="shear", enabled=progress)
    out = []
    pairs = None
    # an optimiser that predicts (ase_granular.optimize.Newton) is kept from step to step,
    # its factor with it, and each increment starts from its linear-response prediction
    # (the optimiser protocol: ase_granular.optimize.protocol)
    predicting = optimizer is not None and capabilities(optimizer).predicts
    opt = optimizer(atoms, logfile=None, **how.cell_kwargs, **(optimizer_kwargs or {})) \
        if predicting else None
    plain = mode == "simple" and ensemble == "volume"
    try:
        for step, strain in enumerate(strains):
            if predicting:
                before = opt.counters()
                if step:
                    if plain:
                        opt.shear_predictor(strain, reference)
                    else:
                        opt.shear_predictor(strain, reference, mode=mode,
                                            stretch=how.stretch(atoms))
                if not opt.run(fmax=fmax, steps=steps):
                    raise RuntimeError(f"{optimizer.__name__} did not reach fmax={fmax:.3g} "
                                       f"in {steps} steps at strain {strain:.6g}")
                after = opt.counters()
                n_steps = after.steps - before.steps
                name = optimizer.__name__.lower()
                counts = {"force_evaluations": after.force_evaluations - before.force_evaluations,
                          "solves": after.solves - before.solves,
                          "method": name if after.fallbacks == before.fallbacks else
                                    f"{name}+fire"}
                wrap_positions(atoms)
            else:
                n_steps, counts = how.step(atoms, strain if step else None)
            network = contact_network(atoms)
            new_pairs = stable_pairs(network)
            record = {"step": step, "strain": float(strain)}
            record.update(how.record(atoms, network))
            record["contacts_made"] = len(new_pairs - pairs) if pairs is not None else 0
            record["contacts_broken"] = len(pairs - new_pairs) if pairs is not None else 0
            record["optimizer_steps"] = n_steps
            record.update(counts)
            record.update(how.labels(record))
            pairs = new_pairs
            out.append(record)
            if writer is not None:
                writer.write(record)
            if callback is not None:
                callback(record, atoms)
            bar.update(1, f"strain {strain:.4f} tau {record['shear_stress']:.3e}")
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    return out


def first_contact_change(atoms, strain_step, max_strain, *, mode="simple", ensemble="volume",
                         pressure=None, tolerance=1e-6, fmax=None, optimizer=None,
                         optimizer_kwargs=None, steps=1_000_000):
    """Strain of the first change of the non-rattler contact set under AQS, by bisection.

    Shears in steps of ``strain_step`` until the contact set differs from the
    initial (relaxed) one, then halves the last interval, each time
    re-shearing from the last state without a change, until the interval is
    shorter than ``tolerance``.  ``mode``, ``ensemble`` and ``pressure`` as in
    :func:`quasistatic_shear` (the initial state is relaxed in the ensemble;
    at fixed pressure each trial keeps the size of the state it starts from).
    Returns None if nothing changes up to
    ``max_strain``; else a dict with ``strain_before`` / ``strain_after``
    (bracket of width <= tolerance), ``made`` and ``broken`` (sets of pairs)
    and leaves ``atoms`` in the relaxed state at ``strain_after``.
    """
    check_strain_grid(max_strain, strain_step)
    check_shear_arguments(mode, ensemble, pressure, optimizer, optimizer_kwargs)
    if isinstance(tolerance, (bool, np.bool_)) or not isinstance(tolerance, numbers.Real) \
            or not 0.0 < tolerance < np.inf:
        raise ValueError(f"tolerance (the bracket's width) must be a positive finite strain, "
                         f"got {tolerance!r}")
    how = Straining.for_run(atoms, mode, ensemble, pressure, fmax, optimizer, optimizer_kwargs,
                            steps)
    how.relax(atoms)
    initial = stable_pairs(contact_network(atoms))

    def strained_from(state, strain):
        restore(atoms, state)
        how.strain(atoms, strain)
        how.relax(atoms)
        return stable_pairs(contact_network(atoms))

    lo, hi = 0.0, None
    lo_state = snapshot(atoms)
    for strain in _strain_grid(max_strain, strain_step)[1:]:
        pairs = strained_from(lo_state, strain)
        if pairs != initial:
            hi, hi_state, hi_pairs = strain, snapshot(atoms), pairs
            break
        lo, lo_state = strain, snapshot(atoms)
    if hi is None:
        return None
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        pairs = strained_from(lo_state, mid)
        if pairs != initial:
            hi, hi_state, hi_pairs = mid, snapshot(atoms), pairs
        else:
            lo, lo_state = mid, snapshot(atoms)
    restore(atoms, hi_state)
    return {"strain_before": float(lo), "strain_after": float(hi),
            "made": hi_pairs - initial, "broken": initial - hi_pairs}


#: most strain increments of one run (each a relaxation): more is a mistaken step
MAX_STRAIN_STEPS = 10**7


def check_strain_grid(max_strain, strain_step):
    """Refuse the strains :func:`quasistatic_shear` refuses, with its ValueError, before any
    work: a finite ``strain_step > 0``, a finite ``max_strain >= 0``, and at most
    :data:`MAX_STRAIN_STEPS` increments."""
    if not (0 < strain_step < np.inf and 0 <= max_strain < np.inf):
        raise ValueError(f"need a finite strain_step > 0 and max_strain >= 0, got "
                         f"strain_step={strain_step!r}, max_strain={max_strain!r}")
    steps = max_strain / strain_step
    if not steps <= MAX_STRAIN_STEPS:
        raise ValueError(f"max_strain / strain_step = {steps:.3g} increments, more than "
                         f"{MAX_STRAIN_STEPS:g} (each a relaxation): got strain_step="
                         f"{strain_step!r}, max_strain={max_strain!r}; choose a larger "
                         "strain_step")


def _strain_grid(max_strain, strain_step):
    """0, step, 2 step, ... up to max_strain (included; exact multiples, no drift)."""
    check_strain_grid(max_strain, strain_step)
    steps = max_strain / strain_step
    n = int(np.ceil(steps - 1e-9))
    return np.minimum(np.arange(n + 1) * strain_step, max_strain)

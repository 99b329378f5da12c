"""Athermal quasistatic simple shear (AQS) through the cell tilt (layer: workflows).

Simple shear of strain ``gamma`` maps ``x -> x + gamma * y``: the cell
``[[L, 0, 0], [e0 L, H, 0], [0, 0, Lz]]`` becomes
``[[L, 0, 0], [e0 L + gamma H, H, 0], [0, 0, Lz]]`` and every position moves
affinely with it (``atoms.set_cell(..., scale_atoms=True)``).  After each
strain increment the energy is minimised at fixed cell.  The tilt grows
without bound; the calculator reduces the lattice, and the positions are
wrapped into the box-flipped cell after each step (a lattice translation of
each disc, the same physical state) so coordinates stay bounded.

Contact changes are counted in the mechanical network, i.e. between
non-rattlers (as in van Deen et al., PRE 90, 020202, 2014): rattlers carry
forces below the relaxation tolerance and their contacts are noise.
"""
import numpy as np
from ase import Atoms

from .analysis import contact_network, mean_diameter, packing_summary, pressure, rattlers
from .cell import apply_shear, wrap_positions
from .interrupts import guarded
from .io import RecordWriter
from .jamming import FORCE_TOLERANCE
from .optimize import relax
from .optimize.protocol import capabilities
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


# ------------------------------------------------------------------ AQS
@guarded
def quasistatic_shear(atoms: Atoms, max_strain: float, strain_step: float, *,
                      fmax: float | None = None, optimizer=None, optimizer_kwargs=None,
                      records=None, progress: bool = True, callback=None,
                      steps: int = 1_000_000) -> list:
    """Shear ``atoms`` quasistatically to ``max_strain`` in increments of ``strain_step``.

    Each step applies the strain increment affinely through the cell tilt
    (:func:`ase_granular.cell.apply_shear`) and minimises the energy at fixed cell until every
    force is below ``fmax``.  The initial state is relaxed first and recorded
    as step 0.

    Parameters
    ----------
    atoms : ase.Atoms
        A packing with a GranularCalculator; left at ``max_strain``.
    max_strain, strain_step : float
        Final simple-shear strain (>= 0) and increment (> 0).
    fmax : float, optional
        Force tolerance (energy / length); default :func:`default_fmax` of the
        initial state.
    optimizer, optimizer_kwargs
        As in :func:`ase_granular.optimize.relax`.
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
    ``strain`` (from the initial cell), ``shear_stress`` and ``pressure``
    (2D, energy / area, from ``atoms.get_stress()``), ``energy``, ``phi``,
    ``energy_per_disc``, ``n_contacts``, ``Z``,
    ``Z_stable``, ``n_rattlers``, ``fmax`` (largest residual force),
    ``contacts_made`` and ``contacts_broken`` (changes of the non-rattler
    contact set since the previous step), ``optimizer_steps``,
    ``force_evaluations`` (FIRE: its steps + 1, as the peer workflows count;
    Newton: its calls of the calculator, FIRE fallbacks included), ``solves``
    (triangular solves with a factor) and ``method`` (``"fire"``, ``"newton"``,
    ``"newton+fire"`` when Newton fell back to FIRE in that step, or the
    optimiser's name).

    With ``optimizer=ase_granular.optimize.Newton`` (any optimiser class that
    predicts, :mod:`ase_granular.optimize.protocol`) one optimiser is kept over the whole run, and each
    increment starts from the affine strain plus the backbone's non-affine
    linear response (:meth:`~ase_granular.optimize.newton.Newton.shear_predictor`)
    before Newton corrects it.  The default stays the package FIRE (the
    measured comparison, and why: ``docs/performance.md``).
    """
    check_strain_grid(max_strain, strain_step)
    reference = atoms.cell.array.copy()
    fmax = default_fmax(atoms) if fmax is None else fmax
    strains = _strain_grid(max_strain, strain_step)
    relax_kwargs = dict(optimizer=optimizer, optimizer_kwargs=optimizer_kwargs, steps=steps)
    writer = RecordWriter(records) if records is not None else None
    bar = ProgressBar(len(strains), label="shear", enabled=progress)
    out = []
    pairs = None
    # an optimiser that predicts (ase_granular.optimize.Newton) is kept from step to step,
    # its factor with it, and each increment starts from its linear-response prediction
    # (the optimiser protocol: ase_granular.optimize.protocol)
    predicting = optimizer is not None and capabilities(optimizer).predicts
    opt = optimizer(atoms, logfile=None, **(optimizer_kwargs or {})) if predicting else None
    try:
        for step, strain in enumerate(strains):
            if predicting:
                before = opt.counters()
                if step:
                    opt.shear_predictor(strain, reference)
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
            else:
                if step:
                    apply_shear(atoms, strain, reference)
                n_steps = relax(atoms, fmax, **relax_kwargs)
                counts = {"force_evaluations": n_steps + 1, "solves": 0, "method": "fire"
                          if optimizer is None else getattr(optimizer, "__name__", "optimizer")}
            wrap_positions(atoms)
            network = contact_network(atoms)
            new_pairs = stable_pairs(network)
            record = {"step": step, "strain": float(strain)}
            record.update(packing_summary(atoms, network))
            record["contacts_made"] = len(new_pairs - pairs) if pairs is not None else 0
            record["contacts_broken"] = len(pairs - new_pairs) if pairs is not None else 0
            record["optimizer_steps"] = n_steps
            record.update(counts)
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


def first_contact_change(atoms, strain_step, max_strain, *, tolerance=1e-6, fmax=None,
                         optimizer=None, optimizer_kwargs=None, steps=1_000_000):
    """Strain of the first change of the non-rattler contact set under AQS, by bisection.

    Shears in steps of ``strain_step`` until the contact set differs from the
    initial (relaxed) one, then halves the last interval, each time
    re-shearing from the last state without a change, until the interval is
    shorter than ``tolerance``.  Returns None if nothing changes up to
    ``max_strain``; else a dict with ``strain_before`` / ``strain_after``
    (bracket of width <= tolerance), ``made`` and ``broken`` (sets of pairs)
    and leaves ``atoms`` in the relaxed state at ``strain_after``.
    """
    reference = atoms.cell.array.copy()
    fmax = default_fmax(atoms) if fmax is None else fmax
    relax_kwargs = dict(optimizer=optimizer, optimizer_kwargs=optimizer_kwargs, steps=steps)
    relax(atoms, fmax, **relax_kwargs)
    initial = stable_pairs(contact_network(atoms))

    def strained_from(state, strain):
        _restore(atoms, state)
        apply_shear(atoms, strain, reference)
        relax(atoms, fmax, **relax_kwargs)
        return stable_pairs(contact_network(atoms))

    lo, hi = 0.0, None
    lo_state = _snapshot(atoms)
    for strain in _strain_grid(max_strain, strain_step)[1:]:
        pairs = strained_from(lo_state, strain)
        if pairs != initial:
            hi, hi_state, hi_pairs = strain, _snapshot(atoms), pairs
            break
        lo, lo_state = strain, _snapshot(atoms)
    if hi is None:
        return None
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        pairs = strained_from(lo_state, mid)
        if pairs != initial:
            hi, hi_state, hi_pairs = mid, _snapshot(atoms), pairs
        else:
            lo, lo_state = mid, _snapshot(atoms)
    _restore(atoms, hi_state)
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


def _snapshot(atoms):
    return atoms.positions.copy(), atoms.cell.array.copy()


def _restore(atoms, state):
    positions, cell = state
    atoms.set_cell(cell, scale_atoms=False)
    atoms.positions = positions

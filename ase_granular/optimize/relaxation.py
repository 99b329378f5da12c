"""Relaxation at fixed cell with any ASE optimiser: :func:`relax` (default the package FIRE)."""
from .fire import FIRE, fire_parameters
from .protocol import capabilities


#: optimiser steps between checks of the FIRE time step in :func:`relax`
ADAPT_EVERY = 5000


def relax(atoms, fmax, *, optimizer=None, optimizer_kwargs=None, steps=1_000_000,
          monitor=None):
    """Minimise the energy at fixed cell until every force is below ``fmax``.

    Parameters
    ----------
    atoms : ase.Atoms
        With a GranularCalculator attached; changed in place.
    fmax : float
        Force tolerance (energy / length).
    optimizer : ase.optimize.Optimizer subclass, optional
        Run silently; default :class:`FIRE`.  For FIRE-like optimisers
        (:mod:`ase_granular.optimize.protocol`: the package's FIRE, ASE's FIRE
        and FIRE2) without ``optimizer_kwargs`` the time steps come from
        :func:`fire_parameters` and are renewed every ``ADAPT_EVERY`` steps if
        the contacts have softened (Hertzian discs relaxing towards jamming),
        by restarting the optimiser.
    optimizer_kwargs : dict, optional
    steps : int
        Most optimiser steps.
    monitor : callable, optional
        ``monitor(steps)`` (the optimiser steps so far) after each run that did not
        converge: every ``ADAPT_EVERY`` steps for FIRE-like optimisers without
        ``optimizer_kwargs``, else once, before the RuntimeError.  It sees
        ``atoms`` as they are; it must not move them.

    Returns
    -------
    int
        The number of optimiser steps.  Raises RuntimeError if not converged
        after ``steps``.
    """
    optimizer = FIRE if optimizer is None else optimizer
    adaptive = optimizer_kwargs is None and capabilities(optimizer).fire_like
    kwargs = fire_parameters(atoms) if adaptive else dict(optimizer_kwargs or {})
    opt = optimizer(atoms, logfile=None, **kwargs)
    done = 0   # steps of earlier, restarted optimisers
    while True:
        chunk = min(ADAPT_EVERY, steps - done - opt.nsteps) if adaptive else steps
        if opt.run(fmax=fmax, steps=chunk):
            return done + int(opt.nsteps)
        if monitor is not None:
            monitor(done + int(opt.nsteps))
        if done + opt.nsteps >= steps:
            raise RuntimeError(f"{optimizer.__name__} did not reach fmax={fmax:.3g} "
                               f"in {steps} steps")
        renewed = fire_parameters(atoms)
        if not 0.7 < renewed["dtmax"] / kwargs["dtmax"] < 1.4:
            done += int(opt.nsteps)
            kwargs = renewed
            opt = optimizer(atoms, logfile=None, **kwargs)

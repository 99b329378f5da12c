"""What the calculator's results belong to: its snapshot of the last configuration, and the
exact check of what changed since (layer: ASE face).

:class:`Snapshot` holds the calculator's own copies of the positions, cell,
pbc, radii and model of its results, the pair view it evaluated and the
positions' low parts; :func:`changes` compares a configuration with it
exactly, in one pass (NaN always a change), so that a result is reused only
for the same bits.  :class:`ThicknessWatch` warns once when an ASE cell
filter keeps squeezing the thickness, on which nothing depends.
"""
import warnings

import numpy as np

from .jit import inline, jit
from .neighbours import NO_OVERLAPS, NO_VECTORS


class ThicknessDriftWarning(UserWarning):
    """The cell's thickness ``Lz`` keeps changing from call to call (see
    :class:`ThicknessWatch`)."""


class ThicknessWatch:
    """Warns once when the thickness ``V / A`` drifts: changed by more than
    :attr:`RELATIVE` in the same direction at :attr:`CALLS` cell changes in a
    row.  The energy does not depend on ``Lz`` (``s_zz = 0``), so an ASE cell
    filter run at ``scalar_pressure`` without the in-plane mask squeezes it
    at every step and never converges; a user who sets ``Lz`` once is not
    warned."""

    RELATIVE = 1e-6
    CALLS = 3

    def __init__(self):
        self.run, self.sign, self.warned = 0, 0, False

    def see(self, before, after):
        change = (after - before) / before
        sign = int(np.sign(change)) if abs(change) > self.RELATIVE else 0
        self.run = self.run + 1 if sign and sign == self.sign else (1 if sign else 0)
        self.sign = sign
        if self.run >= self.CALLS and not self.warned:
            self.warned = True
            warnings.warn(
                f"the cell's thickness Lz has changed at {self.run} cell changes in a row "
                f"(now {after:.6g}): the energy does not depend on it (s_zz = 0), so an ASE "
                "cell filter run at scalar_pressure squeezes it for ever; pass "
                "mask=[1, 1, 0, 0, 0, 1] to the filter (warned once)",
                ThicknessDriftWarning, stacklevel=5)


class Snapshot:
    """The configuration the current results belong to (the calculator's own copies).

    ``positions`` is the snapshot for change detection, written by the
    neighbour list in the pass that reads the positions; ``view`` the
    :class:`~ase_granular.neighbours.PairView` with this calculator's ``k``
    and ``alpha``; ``H``, ``volume`` and ``slope`` the cell as the model
    reads it (:func:`~ase_granular.cell.planar_cell`,
    :func:`~ase_granular.cell.plane_slope`; ``slope`` None for a cell in
    the xy-plane).
    """

    __slots__ = ("positions", "cell", "pbc", "radii", "radii_from_atoms", "H",
                 "volume", "slope", "model", "view", "_list_view", "lo", "overlap_p",
                 "vector_pc", "cell_lo")

    def __init__(self, positions, cell, pbc, radii, radii_from_atoms, H, volume, slope, model):
        self.positions = positions
        self.cell = np.array(cell, dtype=float)
        self.pbc = np.array(pbc, dtype=bool)
        self.radii = radii
        self.radii_from_atoms = radii_from_atoms
        self.H = H
        self.volume = volume
        self.slope = slope
        self.model = model            # (k, alpha, skin)
        self.view = self._list_view = None
        self.lo = None                # the low parts of the positions (a copy), or None
        self.overlap_p = NO_OVERLAPS  # their overlaps and pair vectors, in the list's order
        self.vector_pc = NO_VECTORS
        self.cell_lo = None           # the cell's low parts (3 x 3, a copy), or None

    def __getstate__(self):
        # the views of the list's arrays are not copied (see the list's _Geometry): the
        # copy asks its own list for them
        state = {name: getattr(self, name) for name in self.__slots__}
        state["view"] = state["_list_view"] = None
        return state

    def __setstate__(self, state):
        for name, value in state.items():
            setattr(self, name, value)

    def set_view(self, view):
        """The list's view with this model's ``k`` and ``alpha`` and the state's overlaps (made
        once per list view)."""
        if view is not self._list_view:
            self._list_view = view
            self.view = view._replace(k=float(self.model[0]), alpha=float(self.model[1]),
                                      overlap_p=self.overlap_p, vector_pc=self.vector_pc)

    def set_low_parts(self, lo, overlap_p=NO_OVERLAPS, vector_pc=NO_VECTORS, cell_lo=None):
        """The positions' low parts (or None), the overlaps and pair vectors they give
        (list order), and the cell's low parts (or None)."""
        self.lo = lo
        self.cell_lo = cell_lo
        if lo is None:
            overlap_p, vector_pc = NO_OVERLAPS, NO_VECTORS
        self.overlap_p, self.vector_pc = overlap_p, vector_pc
        if self.view is not None:
            self.view = self.view._replace(overlap_p=overlap_p, vector_pc=vector_pc)


# ------------------------------------------------------------------ change check
@inline
def _differ(a, b):
    """Whether flat arrays ``a`` and ``b`` differ anywhere (NaN differs from itself).

    Counts mismatches over fixed blocks of 256 without branching, which
    vectorises, and stops after the first block with one: an unchanged array
    is read at full speed, a changed one (a move of the discs) usually after
    its first block.
    """
    n = a.shape[0]
    whole = n - n % 256
    for start in range(0, whole, 256):
        count = 0
        for q in range(256):
            count += a[start + q] != b[start + q]
        if count:
            return True
    count = 0
    for q in range(whole, n):
        count += a[q] != b[q]
    return count != 0


@jit
def differ(a, b):
    """Whether arrays ``a`` and ``b`` of one shape differ anywhere (:func:`_differ`)."""
    return _differ(a.ravel(), b.ravel())


@jit
def changes(positions, old_positions, cell, old_cell, pbc, old_pbc, radius, old_radius):
    """Exact comparison of a configuration with the last one, in one pass.

    Returns a bit mask: 1 positions, 2 cell, 4 pbc, 8 radius changed.  NaN
    compares unequal, so a NaN input is always seen as a change.  Shapes must
    match.
    """
    changed = 0
    if _differ(positions.ravel(), old_positions.ravel()):
        changed |= 1
    if _differ(cell.ravel(), old_cell.ravel()):
        changed |= 2
    for n in range(3):
        if pbc[n] != old_pbc[n]:
            changed |= 4
    if _differ(radius, old_radius):
        changed |= 8
    return changed

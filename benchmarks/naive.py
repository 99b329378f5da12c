"""The original note's rule, written the naive way with matscipy + numpy.

A rejected design kept in the benchmarks as a baseline: the rows "the note's
rule" of the table "Speed versus error" in ``docs/performance.md`` (the
suite's ``accuracy`` section) measure it against the package's list.

This is strategy (3) of the speed-versus-error study, the approach a first
implementation would take:

- list: the pairs ``i < j`` closer than ``sigma_ij + margin`` at the build
  (``matscipy.neighbours.neighbour_list('ij')``, per-disc cutoffs
  ``r_i + margin / 2``), one entry per pair, no image shift stored;
- reuse: while the largest displacement of any disc since the build
  (minimum image, Cartesian) stays under a fixed ``tolerance`` that is *not*
  tied to the margin (a complete list needs ``2 max|u| < margin`` and no
  cell deformation);
- pair vector: minimum image by rounding fractional coordinates,
  ``ds = (x_j - x_i) H^-1; ds -= rint(ds); D = ds H``.

With ``tolerance > margin / 2`` two discs moving towards each other can come
into contact without being listed: a missed contact, whose energy and forces
are silently lost.  The numpy maths is the baseline's
(:func:`baseline.numpy_pair_terms`).
"""
import numpy as np
from matscipy.neighbours import neighbour_list

from .baseline import numpy_pair_terms


class NaiveVerlet:
    """``NaiveVerlet(radii, margin, tolerance)(positions, cell)`` -> ``(E, F, S, contacts)``."""

    def __init__(self, radii, margin, tolerance, k=1.0, alpha=2.0):
        self.radii = np.asarray(radii, dtype=float)
        self.margin = float(margin)
        self.tolerance = float(tolerance)
        self.k, self.alpha = k, alpha
        self.builds = 0
        self.i = self.j = self.sigma = self.x_build = None

    def __call__(self, positions, cell):
        H = cell[:2, :2]
        H_inv = np.linalg.inv(H)
        xy = positions[:, :2]
        if self.i is None or self._largest_displacement(xy, H, H_inv) >= self.tolerance:
            self._build(positions, cell)
        ds = (xy[self.j] - xy[self.i]) @ H_inv
        ds -= np.rint(ds)
        return numpy_pair_terms(ds @ H, self.i, self.j, self.sigma, len(xy), self.k,
                                self.alpha, abs(np.linalg.det(cell)))

    def _largest_displacement(self, xy, H, H_inv):
        ds = (xy - self.x_build) @ H_inv
        ds -= np.rint(ds)
        u = ds @ H
        return float(np.sqrt(np.einsum("pa,pa->p", u, u).max()))

    def _build(self, positions, cell):
        i, j = neighbour_list("ij", positions=positions, cell=cell, pbc=[True, True, False],
                              cutoff=self.radii + 0.5 * self.margin)
        keep = i < j
        self.i, self.j = i[keep], j[keep]
        self.sigma = self.radii[self.i] + self.radii[self.j]
        self.x_build = positions[:, :2].copy()
        self.builds += 1

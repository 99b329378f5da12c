"""What a user could write instead: plain numpy + matscipy, and ASE's default machinery.

- :class:`NumpyCached` is the matscipy peer's ``numpy_cached`` baseline
  (its ``CachedPairs``) re-implemented here so
  that it runs side by side with the package in the same process: pairs
  ``i < j`` within ``r_i + r_j + skin`` and their image shift vectors, built
  once with ``matscipy.neighbours.neighbour_list('ijS')``; each call recomputes
  the pair vectors from the current positions and does the maths in numpy.
  It never rebuilds, so it is timed only, never used along a trajectory.
- :func:`numpy_pair_terms` is that numpy maths, shared with the naive
  strategy (:mod:`naive`).
- :class:`TrivialCalculator` is an ASE Calculator whose ``calculate()`` only
  stores zeros: what ASE's default ``check_state`` / ``atoms.copy()`` /
  ``get_property`` cost per call before any physics.
"""
import numpy as np
from ase.calculators.calculator import Calculator, all_changes
from matscipy.neighbours import neighbour_list


def numpy_pair_terms(D, i, j, sigma, n, k, alpha, volume, forces=True, stress=True):
    """Energy, forces (N x 3) and ASE Voigt stress of candidate pairs, in numpy.

    ``D`` (P x 2) are the vectors from disc ``i`` to disc ``j``, ``sigma`` the
    contact distances; only overlapping candidates contribute.  Returns
    ``(energy, forces or None, stress or None, contacts)``.
    """
    d = np.sqrt(np.einsum("pa,pa->p", D, D))
    delta = sigma - d
    m = delta > 0
    i, j, d, D, delta = i[m], j[m], d[m], D[m], delta[m]
    energy = k / alpha * np.sum(delta ** alpha)
    contacts = int(m.sum())
    if not forces:
        return energy, None, None, contacts
    g = (-k * delta ** (alpha - 1) / d)[:, None] * D        # force on i from j
    f = np.zeros((n, 3))
    f[:, 0] = np.bincount(i, g[:, 0], n) - np.bincount(j, g[:, 0], n)
    f[:, 1] = np.bincount(i, g[:, 1], n) - np.bincount(j, g[:, 1], n)
    if not stress:
        return energy, f, None, contacts
    w = g.T @ D / volume          # (1/V) dE/d(strain): ASE's sign, negative under compression
    voigt = np.array([w[0, 0], w[1, 1], 0.0, 0.0, 0.0, 0.5 * (w[0, 1] + w[1, 0])])
    return energy, f, voigt, contacts


class NumpyCached:
    """The peers' cached-pairs numpy baseline (one list build, never rebuilt).

    ``NumpyCached(atoms, skin)(xy, forces, stress)`` with ``xy`` the current
    N x 2 positions returns ``(energy, forces, stress, contacts)`` like
    :func:`numpy_pair_terms`.
    """

    def __init__(self, atoms, skin, k=1.0, alpha=2.0):
        radii = atoms.arrays["radius"]
        i, j, S = neighbour_list("ijS", atoms, radii + 0.5 * skin)
        m = i < j
        self.i, self.j = i[m], j[m]
        self.shift = S[m][:, :2] @ atoms.cell.array[:2, :2]
        self.sigma = radii[self.i] + radii[self.j]
        self.n = len(atoms)
        self.k, self.alpha = k, alpha
        self.volume = abs(np.linalg.det(atoms.cell.array))

    def __call__(self, xy, forces=True, stress=True):
        D = xy[self.j] - xy[self.i] + self.shift
        return numpy_pair_terms(D, self.i, self.j, self.sigma, self.n, self.k, self.alpha,
                                self.volume, forces, stress)


class TrivialCalculator(Calculator):
    """ASE's default calculator machinery around no physics (zeros)."""

    implemented_properties = ["energy", "free_energy", "forces", "stress"]

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)    # self.atoms = atoms.copy()
        n = len(self.atoms)
        self.results = {"energy": 0.0, "free_energy": 0.0, "forces": np.zeros((n, 3)),
                        "stress": np.zeros(6)}

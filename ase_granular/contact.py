r"""The contact law and the contact test: the only definition of both.

Layer: core, below every consumer.  Two discs of radii ``r_i`` and ``r_j`` at
distance ``d`` (to the other disc or to any periodic image of it) overlap by

.. math:: \delta = \sigma - d, \qquad \sigma = r_i + r_j .

**The contact test** is ``delta > 0``, computed exactly so, from the same
``d``, by every consumer (energy, forces, stress, Hessian, elastic terms,
contacts and rattlers): a pair exactly at contact is out of contact for all.
**The contact law** is the pair energy and its first two derivatives with
respect to the distance, for ``delta > 0`` (0 otherwise):

.. math::

    \phi(d)   &= k \, \delta^\alpha / \alpha            \\
    \phi'(d)  &= -k \, \delta^{\alpha - 1}               \\
    \phi''(d) &= k (\alpha - 1) \, \delta^{\alpha - 2}

(``alpha = 2`` harmonic, ``alpha = 2.5`` Hertzian; O'Hern, Silbert, Liu and
Nagel, PRE 68, 011306, 2003).  Each function exists compiled (numba, inlined
into the kernels) and as a numpy twin with a trailing ``_array``; a new law
is a change here and nowhere else.  :func:`energy_difference` forms
``phi(delta1) - phi(delta0)`` without subtracting two energies.  The model
and its conventions: ``docs/theory.md``, section "The model".
"""
import numpy as np

from .jit import inline



# ---------------------------------------------------------------- compiled
@inline
def in_contact(delta):
    """The contact test: ``delta > 0`` (False for NaN)."""
    return delta > 0.0


@inline
def force_magnitude(delta, k, alpha):
    """``-phi' = k delta**(alpha - 1)`` for ``delta >= 0`` (0 at ``delta = 0``).

    The common exponents avoid ``pow``: ``alpha = 2`` is ``k delta``,
    ``alpha = 2.5`` is ``k delta sqrt(delta)``.
    """
    if alpha == 2.0:
        return k * delta
    if alpha == 2.5:
        return k * delta * np.sqrt(delta)
    return k * delta ** (alpha - 1.0)


@inline
def energy_times_alpha(delta, fmag):
    """``alpha phi = k delta**alpha = delta (-phi')``, from the force magnitude.

    Kept apart from the division by ``alpha`` so that a kernel sums
    ``alpha phi`` and divides once.
    """
    return fmag * delta


@inline
def stiffness(delta, fmag, alpha):
    """``phi'' = (alpha - 1) k delta**(alpha - 2) = (alpha - 1) (-phi') / delta`` (``delta > 0``)."""
    return (alpha - 1.0) * fmag / delta


@inline
def derivatives(delta, k, alpha):
    """``(phi', phi'')`` of a pair in contact (``delta > 0``)."""
    fmag = force_magnitude(delta, k, alpha)
    return -fmag, stiffness(delta, fmag, alpha)


@inline
def energy(delta, k, alpha):
    """``phi = k delta**alpha / alpha`` in contact, else 0."""
    if not in_contact(delta):
        return 0.0
    return energy_times_alpha(delta, force_magnitude(delta, k, alpha)) / alpha


@inline
def energy_difference(delta0, delta1, change, k, alpha):
    """``phi(delta1) - phi(delta0)``, with ``change = delta1 - delta0`` computed apart.

    When both are in contact the difference is formed without subtracting
    the two energies, so it is accurate to the rounding of the change, not of
    the energy: ``k change (2 delta0 + change) / 2`` for ``alpha = 2``, else
    ``k delta0**alpha expm1(alpha log1p(change / delta0)) / alpha``.  (A line
    search near a minimum compares changes far below the energy's rounding.)
    """
    if in_contact(delta0) and in_contact(delta1):
        if alpha == 2.0:
            return 0.5 * k * change * (2.0 * delta0 + change)
        return k / alpha * delta0 ** alpha * np.expm1(alpha * np.log1p(change / delta0))
    return energy(delta1, k, alpha) - energy(delta0, k, alpha)


# ---------------------------------------------------------------- numpy twins
def overlap_array(sigma, distance):
    """``delta = sigma - d`` (arrays); the contact test is ``delta > 0``."""
    return np.asarray(sigma, dtype=float) - np.asarray(distance, dtype=float)


def energy_array(delta, k, alpha):
    """``phi = k delta**alpha / alpha`` where ``delta > 0``, else 0."""
    delta = np.maximum(np.asarray(delta, dtype=float), 0.0)
    return k * delta ** alpha / alpha


def force_array(delta, k, alpha):
    """``-phi' = k delta**(alpha - 1)`` where ``delta > 0``, else 0."""
    delta = np.maximum(np.asarray(delta, dtype=float), 0.0)
    return k * delta ** (alpha - 1.0)


def stiffness_array(delta, k, alpha):
    """``phi'' = k (alpha - 1) delta**(alpha - 2)`` where ``delta > 0``, else 0."""
    delta = np.asarray(delta, dtype=float)
    out = np.zeros_like(delta)
    touching = delta > 0.0
    out[touching] = k * (alpha - 1.0) * delta[touching] ** (alpha - 2.0)
    return out


def overlap_for_force(force, k, alpha):
    """The overlap whose contact force is ``force``: ``(force / k)**(1 / (alpha - 1))``.

    The inverse of :func:`force_array` (``force <= 0`` gives 0).
    """
    return (max(float(force), 0.0) / k) ** (1.0 / (alpha - 1.0))

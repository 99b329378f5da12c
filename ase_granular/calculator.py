"""GranularCalculator: the ASE face of the package (layer: ASE face).

Energy, forces and stress of 2D soft discs on a periodic, possibly sheared
cell.  Data flows one way: Atoms -> cell checks (:mod:`~ase_granular.cell`)
-> neighbour list (:mod:`~ase_granular.neighbours`) -> pair view -> kernel
(:mod:`~ase_granular.kernels`) -> results.  The calculator owns the snapshot
of the configuration its results belong to (:mod:`~ase_granular.snapshot`, with the
exact check of what changed); consumers that need the pairs
themselves (minimisers, Hessian, analysis) ask :meth:`GranularCalculator.pair_view`.
Conventions (cell, properties, units, the stress sign): ``docs/theory.md``,
section "Cell, properties and units".
"""
import copy
import numbers

import numpy as np
from ase import Atoms
from ase.calculators.calculator import (Calculator, PropertyNotImplementedError,
                                        all_changes)

from . import extended, kernels
from .cell import planar_area, planar_cell, plane_slope
from .hessian import hessian_matrix
from .neighbours import NeighbourList, PairView, default_skin
from .snapshot import ThicknessDriftWarning  # noqa: F401 (its documented name here too)
from .snapshot import Snapshot, ThicknessWatch, changes, differ
from .threads import chunks_for

# properties only the per-disc kernel computes
_PER_DISC = frozenset(("energies", "stresses"))
# changes() bit mask -> names of what changed
_CHANGES = tuple(tuple(name for bit, name in ((1, "positions"), (2, "cell"), (4, "pbc"),
                                               (8, "radius")) if mask & bit)
                 for mask in range(16))


class GranularCalculator(Calculator):
    """Soft repulsive discs in 2D: ``E_ij = k (r_i + r_j - d_ij)**alpha / alpha``.

    The energy of an overlapping pair (``d_ij < r_i + r_j``, ``d_ij`` the
    distance between the discs or between a disc and any periodic image of the
    other, or of itself) counts once; non-overlapping pairs cost nothing.
    ``alpha = 2`` is the harmonic model, ``alpha = 2.5`` Hertzian; any
    ``alpha > 1`` works.  The law itself is :mod:`ase_granular.contact`.

    Parameters
    ----------
    k : float
        Stiffness, positive (energy / length**alpha).
    alpha : float
        Exponent of the overlap, above 1.
    radii : float, or array of N positive floats, optional
        Disc radii; one number gives every disc that radius.  None (default)
        reads ``atoms.arrays['radius']`` at every call.
    skin : float, optional
        Verlet skin of the neighbour list (length, >= 0).  None uses 0.2 times
        the mean disc diameter (the benchmarks' skin study); 0 rebuilds the
        list at every call.

    Notes
    -----
    **Cell.** ``cell = [[L, 0, 0], [e L, H, 0], [0, 0, Lz]]`` (any in-plane
    basis works, and any tilt: the lattice is reduced internally),
    ``pbc = (True, True, False)``; z positions are ignored.  Out-of-plane
    parts of the cell are read the same way (:mod:`ase_granular.cell`): the
    discs' lattice is the xy projection of the first two cell vectors,
    ``cell[:2, :2]``; the z components of ``a1``, ``a2`` and the third
    vector change neither energy nor forces, and ``V = |det(cell)|`` divides
    the stress.  So ASE's cell filters without a mask, its
    ``calculate_numerical_stress`` and ``FiniteDifferenceCalculator`` work.
    A cell whose xy projection has no area, or with no volume, is refused
    (ValueError with the values; with a cell filter, ``mask=[1, 1, 0, 0, 0, 1]``
    keeps the cell in the plane).  A cell filter with ``scalar_pressure``
    needs that mask: nothing resists a squeeze along z, so without it ``Lz``
    shrinks for ever; ``scalar_pressure = p / Lz`` for a 2D pressure ``p``.

    **Properties**, in ASE's units of the inputs:

    - ``energy`` (= ``free_energy``) and ``energies`` (per disc, half of each
      pair);
    - ``forces`` (N x 3, z = 0);
    - ``stress``: ASE Voigt ``[xx, yy, zz, yz, xz, xy]``, energy per volume
      with ``V = |det(cell)| = area * |Lz|``, sign ``(1/V) dE/d(strain)``,
      so it is negative under compression (the 2D pressure in energy per area
      is ``-(s_xx + s_yy) / 2 * |Lz|``); zz is 0, and yz, xz are 0 for a cell
      whose first two vectors lie in the xy-plane (below).  ``stresses``: per
      disc, same convention, summing to ``stress``.

    **Stress of a general cell.**  ASE strains the cell and the positions
    alike, ``cell -> cell F``, ``x -> x F`` (``F = I + eps``, 3x3, rows).
    The energy sees only in-plane pair vectors ``D``.  Lift ``D`` into the
    plane of ``a1`` and ``a2``, ``D3 = (D, D . c)`` with ``c`` its slope
    (:func:`~ase_granular.cell.plane_slope`: ``z = p . c`` on that plane,
    ``c = 0`` for a cell in the xy-plane); after the strain its xy part is
    ``(D3 F)[:2] = D F[:2, :2] + (D . c) F[2, :2]``.  So
    ``dE/dF_ab = -sum D3_a f_b`` for ``b`` in x, y, 0 for ``b = z`` (no force
    along z), and ``s = sym(dE/dF) / V``::

        s_ab = -W_ab / V                       a, b in x, y;  W = sum D (x) f
        s_zz = 0
        s_bz = (c_x s_xb + c_y s_yb) / 2       b = x, y  (yz, xz)

    This is ASE's finite-difference stress for discs in the plane of ``a1``
    and ``a2`` (``z = p . c``; any common z when ``c = 0``, as in every
    packing the package makes).  ASE's strains also carry each atom's z with
    the cell: an atom at the height ``h_k = z_k - p_k . c`` above that plane
    then moves in-plane by ``h_k eps_zx`` (and ``eps_zy``), which adds
    ``-sum_k h_k F_k / (2V)`` to (xz, yz).  That term is 0 at force balance
    and for discs in one plane; it is left out, so that no property depends
    on z (docs/theory.md, "Out-of-plane cell parts").

    **Positions in double-double.** If ``atoms.arrays["positions_lo"]`` is
    present (N x 3, the low parts of the positions, ``|lo| <= ulp / 2``), the
    discs are at ``positions + positions_lo``: each pair's overlap is formed
    in double-double (:mod:`ase_granular.extended`) and every property, and
    every consumer of :meth:`pair_view`, uses it.  The results are accurate to
    a few ulps of the force scale however small the overlaps, not to ``eps L``
    (``docs/theory.md``, "Positions in double-double").  A change of the low
    parts is a change of the positions; without them nothing is computed in
    double-double.  An optimiser that moves the positions in double leaves the
    low parts behind: the package's refuse them, and
    :func:`ase_granular.extended.add_displacement` moves both.

    Coincident discs (distance exactly 0) have their finite energy
    ``k sigma**alpha / alpha`` but exert no force and no stress on each other.

    **Cost.** Only what is asked is computed, in one compiled pass.  The
    calculator remembers which properties were asked for the previous
    configuration and computes those together at the next one (ASE asks for
    forces and stress in separate calls), so an optimiser that asks only for
    forces never pays for stress.  State changes are detected by exact
    comparison of positions, cell, pbc, number of discs and radii, without
    ASE's ``atoms.copy()``.
    """

    implemented_properties = ["energy", "free_energy", "energies", "forces",
                              "stress", "stresses"]
    default_parameters = {"k": 1.0, "alpha": 2.0, "radii": None, "skin": None}
    nolabel = True

    def __init__(self, k: float = 1.0, alpha: float = 2.0, radii=None,
                 skin: float | None = None, **kwargs):
        self._state = None      # the configuration the results belong to
        self._nlist = None
        self._asked = set()     # properties asked for the current configuration
        self._anticipated = set()
        self._thickness = ThicknessWatch()
        super().__init__(k=k, alpha=alpha, radii=radii, skin=skin, **kwargs)

    def __copy__(self):
        """An independent calculator: a shallow copy would share the cached list and
        snapshot, so the copy's next configuration would change the original's results."""
        return copy.deepcopy(self)

    # ---------------------------------------------------------------- parameters
    def set(self, **kwargs):
        merged = dict(self.parameters or {}, **kwargs)
        _check_parameters(merged)
        if kwargs.get("radii") is not None:
            kwargs["radii"] = np.array(kwargs["radii"], dtype=float)
        changed = super().set(**kwargs)
        if changed:
            self.reset()
            self._nlist = None
        return changed

    def reset(self):
        self._state = None
        self.results = {}

    @property
    def atoms(self):
        """The configuration of the current results, as a new Atoms (or None)."""
        st = self._state
        if st is None:
            return None
        atoms = Atoms(numbers=np.zeros(len(st.positions), dtype=int),
                      positions=st.positions, cell=st.cell, pbc=st.pbc)
        if st.radii_from_atoms:
            atoms.arrays["radius"] = st.radii.copy()
        return atoms

    @atoms.setter
    def atoms(self, value):
        # ASE sets this to None on reset and to a copy before computing; the
        # calculator keeps its own snapshot instead, so any assignment only
        # invalidates it.
        self._state = None

    @property
    def neighbour_list(self):
        """The current :class:`~ase_granular.neighbours.NeighbourList` (or None)."""
        return self._nlist

    # ------------------------------------------------------------ ASE protocol
    def check_state(self, atoms, tol=None):
        """Exact, cheap comparison with the configuration of the results."""
        st = self._state
        if st is None:
            return list(all_changes) + ["radius"]
        pos = atoms.arrays["positions"]
        if pos.shape != st.positions.shape or pos.dtype != np.float64:
            return list(all_changes) + ["radius"]     # validated by the update
        p = self.parameters
        if (p["k"], p["alpha"], p["skin"]) != st.model:
            # changed in place, not through set(): check and start afresh
            _check_parameters(p)
            self._nlist = None
            return list(all_changes) + ["radius"]
        radius = atoms.arrays.get("radius") if st.radii_from_atoms else p["radii"]
        old_radius = st.radii
        if radius is None or getattr(radius, "shape", None) != old_radius.shape or \
                radius.dtype != np.float64:
            return list(all_changes) + ["radius"]
        mask = changes(pos, st.positions, atoms.cell.array, st.cell, atoms.pbc, st.pbc,
                       radius, old_radius)
        lo = atoms.arrays.get("positions_lo")
        if lo is not None or st.lo is not None:       # positions in double-double
            if lo is None or st.lo is None or getattr(lo, "shape", None) != st.lo.shape or \
                    getattr(lo, "dtype", None) != np.float64 or differ(lo, st.lo):
                mask |= 1
        cell_lo = atoms.info.get("cell_lo")
        if cell_lo is not None or st.cell_lo is not None:     # and the cell
            if cell_lo is None or st.cell_lo is None or \
                    not np.array_equal(cell_lo, st.cell_lo):
                mask |= 2
        return _CHANGES[mask]

    def get_property(self, name, atoms=None, allow_calculation=True):
        if name not in self.implemented_properties:
            raise PropertyNotImplementedError(f"{name} property not implemented")
        if atoms is None:
            atoms = self.atoms
            if atoms is None:
                raise ValueError("the calculator has no atoms: pass an Atoms object")
            changes = []
        else:
            changes = self.check_state(atoms)
            if changes:
                self.results = {}
                self._anticipated = self._asked
                self._asked = set()
        if allow_calculation:  # otherwise a probe (e.g. a trajectory writer's), not a request
            self._asked.add(name)
        if name not in self.results:
            if not allow_calculation:
                return None
            self._compute(atoms, {name} | self._anticipated, changes)
        result = self.results[name]
        return result.copy() if isinstance(result, np.ndarray) else result

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        """Compute ``properties`` for ``atoms`` (ASE's entry point).

        Raises ASE's ``PropertyNotImplementedError``, as :meth:`get_property`
        does, for a property not in :attr:`implemented_properties`.
        """
        if isinstance(properties, str):
            raise TypeError(f"properties must be a list of names, e.g. [{properties!r}], "
                            f"not the string {properties!r}")
        for name in properties:
            if name not in self.implemented_properties:
                raise PropertyNotImplementedError(f"{name} property not implemented")
        if atoms is None:
            atoms = self.atoms
        changes = self.check_state(atoms)
        if changes:
            self.results = {}
        self._compute(atoms, set(properties), changes)

    def get_hessian(self, atoms: Atoms, ndim: int = 2):
        """The exact Hessian of the energy.

        Parameters
        ----------
        atoms : ase.Atoms
        ndim : {2, 3}
            Coordinates per disc: rows and columns ``x0, y0, x1, y1, ...``, or
            with an empty z row and column per disc for ASE tools.

        Returns
        -------
        scipy.sparse.csr_matrix
            ``ndim N x ndim N``, energy / length**2; see :mod:`ase_granular.hessian`.
        """
        return hessian_matrix(self, atoms, ndim)

    def pair_view(self, atoms: Atoms) -> PairView:
        """The current pairs of ``atoms``: a read-only :class:`~ase_granular.neighbours.PairView`.

        Brings the neighbour list up to date for ``atoms`` (validating the
        input like any property) and returns the view every kernel takes:
        indices, image vectors, positions and radii in the list's order, ``k``,
        ``alpha`` and the order maps.  For compiled consumers (minimisers, the
        Hessian, elastic terms, contact analysis).  Valid until the next
        change of the configuration.
        """
        changes = self.check_state(atoms)
        if changes:
            self.results = {}
            try:
                self._update_state(atoms, self._state, changes)
            except Exception:
                self.reset()
                raise
        return self._current_view()

    def chunk_plan(self):
        """How a threaded kernel splits the current list now: a
        :class:`~ase_granular.threads.ChunkPlan`, or None for the serial kernels (one
        thread, or fewer discs than :data:`ase_granular.threads.MIN_DISCS`;
        :func:`ase_granular.threads.chunks_for`)."""
        chunks = chunks_for(len(self._nlist.order))
        return None if chunks == 1 else self._nlist.chunk_plan(chunks)

    def _current_view(self):
        """The state's pair view; after a copy (which copies no view) the list's, anew."""
        st = self._state
        if st.view is None:
            st.set_view(self._nlist.view)
        return st.view

    # -------------------------------------------------------------- the work
    def _compute(self, atoms, wanted, changes):
        try:
            self._evaluate(atoms, wanted, changes)
        except Exception:
            self.reset()  # nothing is cached from a failed evaluation
            raise

    def _evaluate(self, atoms, wanted, changes):
        st = self._state
        if st is None or changes:
            st = self._update_state(atoms, st, changes)
        view = self._current_view()     # spread out: see the kernels' performance notes
        res = {}
        if wanted & _PER_DISC:
            energies, res["forces"], virials = kernels.evaluate_per_disc(
                view, self.chunk_plan())
            e = energies.sum()
            res["energies"] = energies
            res["stresses"] = _voigt(virials.reshape(-1, 4), st.volume)
            res["stress"] = _voigt(virials.sum(axis=0).reshape(1, 4), st.volume)[0]
        elif "stress" in wanted:
            e, res["forces"], res["stress"] = kernels.evaluate_energy_forces_stress(
                view, st.volume, self.chunk_plan())
        elif "forces" in wanted:
            e, res["forces"] = kernels.evaluate_energy_forces(view, self.chunk_plan())
        else:
            e = kernels.evaluate_energy(view, self.chunk_plan())
        if st.slope is not None:      # a1, a2 out of the xy-plane: yz and xz (class notes)
            for name in ("stress", "stresses"):
                if name in res:
                    _tilted_plane_stress(res[name], st.slope)
        res["energy"] = res["free_energy"] = e
        self.results.update(res)

    def _update_state(self, atoms, old, changes):
        """Check what changed, bring the neighbour list up to date, snapshot."""
        self._state = None
        positions = atoms.arrays["positions"]
        if old is not None and changes == ("positions",):
            # the common case (a minimiser's or a user's move): update in place;
            # the list copies the positions into our snapshot as it reads them
            # (check_state saw the snapshot's dtype and shape: no checks needed)
            old.set_view(self._nlist.update(positions, old.H, old.positions, same_cell=True))
            self._low_parts(atoms, old)
            self._state = old
            return old
        positions = _checked_positions(atoms)
        if old is None or "cell" in changes or "pbc" in changes:
            H, volume = planar_cell(atoms.cell.array, atoms.pbc)
            slope = plane_slope(atoms.cell.array)
            if old is not None:
                self._thickness.see(old.volume / planar_area(old.H), volume / planar_area(H))
        else:
            H, volume, slope = old.H, old.volume, old.slope
        nl = self._nlist
        if old is None or "radius" in changes or "numbers" in changes:
            radii, from_atoms = self._radii(atoms)
            if nl is not None and not np.array_equal(nl.user_radii, radii):
                nl = None
        else:
            radii, from_atoms = old.radii, old.radii_from_atoms
        if nl is None:
            nl = self._nlist = NeighbourList(radii, self._skin(radii))
        snapshot = old.positions if old is not None and old.positions.shape == \
            positions.shape else np.empty(positions.shape)
        p = self.parameters
        st = Snapshot(snapshot, atoms.cell.array, atoms.pbc, radii, from_atoms, H, volume,
                    slope, (p["k"], p["alpha"], p["skin"]))
        # a change of the out-of-plane parts alone keeps the lattice: no new geometry
        same_cell = old is not None and ("cell" not in changes or np.array_equal(H, old.H))
        st.set_view(nl.update(positions, H, snapshot, same_cell=same_cell))
        self._low_parts(atoms, st)
        self._state = st
        return st

    def _low_parts(self, atoms, st):
        """Read ``atoms.arrays["positions_lo"]`` (and the cell's ``atoms.info["cell_lo"]``)
        into the state, with the overlaps they give
        (:func:`ase_granular.extended.pair_overlaps`), or clear them.

        The list holds every pair within ``r_i + r_j + margin`` of the high parts;
        the low parts move a pair vector by at most ``2 max |lo|``, and the cell's
        by at most the ``cell_reach`` of the overlaps, so the list is rebuilt if
        its margin is not above their sum.
        """
        lo = atoms.arrays.get("positions_lo")
        cell_lo = atoms.info.get("cell_lo")
        if lo is None:
            if cell_lo is not None:
                raise ValueError("atoms.info['cell_lo'] (the cell's low parts) needs the "
                                 "positions' low parts too: add atoms.arrays['positions_lo'] "
                                 "(zeros will do), or delete atoms.info['cell_lo']")
            if st.lo is not None:
                st.set_low_parts(None)
            return
        positions = st.positions
        lo, reach = extended.checked_lo(positions, lo)
        H_lo = extended.checked_cell_lo(atoms.cell.array, cell_lo)
        nl = self._nlist
        for _ in range(2):
            if not nl.last_margin > reach:           # the margin of the update just made
                if not nl.skin > 0.0:
                    raise ValueError("positions_lo needs a neighbour list with a skin: skin=0 "
                                     "lists only the pairs the high parts put in contact; "
                                     "pass skin=None (the default) or a positive skin")
                st.set_view(nl.rebuild(positions, st.H, st.positions.copy()))
            overlap_p, vector_pc, cell_reach = extended.pair_overlaps(positions, lo, st.H,
                                                                      st.view, H_lo)
            if not cell_reach or nl.last_margin > reach + cell_reach:
                break
            reach += cell_reach                      # rebuild once: then the margin is the skin
        st.set_low_parts(lo, overlap_p, vector_pc,
                         None if cell_lo is None else np.array(cell_lo, dtype=float))

    def disc_radii(self, atoms):
        """The radii this calculator uses for ``atoms`` (a new array, checked):
        its ``radii`` (a number broadcast to every disc), else
        ``atoms.arrays['radius']``."""
        return self._radii(atoms)[0].copy()

    def _radii(self, atoms):
        given = self.parameters["radii"]
        if given is not None and np.ndim(given) == 0:
            given = np.full(len(atoms), given, dtype=float)
        from_atoms = given is None
        if from_atoms:
            if "radius" not in atoms.arrays:
                raise ValueError("no radii: set atoms.arrays['radius'] or pass radii= to "
                                 "GranularCalculator")
            radii = atoms.arrays["radius"]
        else:
            radii = given
        radii = _real_array("radii", radii)   # own copy: later changes are detected
        if radii.shape != (len(atoms),):
            raise ValueError(f"radii must have one entry per disc: expected shape "
                             f"({len(atoms)},), got {radii.shape}")
        _check_radii(radii)
        return radii, from_atoms

    def _skin(self, radii):
        skin = self.parameters["skin"]
        return default_skin(radii) if skin is None else float(skin)


class NotGranular(TypeError, ValueError):
    """``atoms.calc`` is not a GranularCalculator (a TypeError; a ValueError too, as the
    analysis functions raised before)."""


def granular_calculator(atoms, who="ase_granular"):
    """``atoms.calc`` if it is a :class:`GranularCalculator`, else :class:`NotGranular`.

    The package's one test of "is this our calculator", for every consumer
    that needs the pair view, the list or the Hessian; ``who`` names the
    consumer in the message.
    """
    calc = atoms.calc
    if not isinstance(calc, GranularCalculator):
        got = "no calculator" if calc is None else type(calc).__name__
        raise NotGranular(f"{who} needs atoms.calc to be a GranularCalculator (got {got}): "
                          "atoms.calc = GranularCalculator()")
    return calc


def _voigt(virials, volume):
    """Rows ``[wxx, wxy, wyx, wyy]`` of virials -> ASE Voigt stress ``-W / V``."""
    out = np.zeros((len(virials), 6))
    out[:, 0] = virials[:, 0]
    out[:, 1] = virials[:, 3]
    out[:, 5] = virials[:, 1]
    out *= -1.0 / volume
    return out


def _tilted_plane_stress(stress, c):
    """Set yz, xz of Voigt stress rows (in place) for the plane slope ``c`` (class notes).

    ``s_yz = (c_x s_xy + c_y s_yy) / 2``, ``s_xz = (c_x s_xx + c_y s_xy) / 2``:
    the strain derivative with each pair vector lifted into the plane of
    ``a1`` and ``a2``.
    """
    stress[..., 3] = 0.5 * (c[0] * stress[..., 5] + c[1] * stress[..., 1])
    stress[..., 4] = 0.5 * (c[0] * stress[..., 0] + c[1] * stress[..., 5])


def _real(name, value):
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def _real_array(name, values):
    """A float copy of an array of real numbers; TypeError for bool, complex, text, objects."""
    array = np.asarray(values)
    if array.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be an array of numbers (real, not {array.dtype})")
    return np.array(array, dtype=float)


def _checked_positions(atoms):
    """``atoms.arrays['positions']``, if it is the N x 3 float64 array ASE keeps."""
    positions = atoms.arrays["positions"]
    if positions.dtype != np.float64:
        raise TypeError(f"positions must be float64, got dtype {positions.dtype}: set them "
                        "with atoms.set_positions(...)")
    if positions.shape != (len(atoms), 3):
        raise ValueError(f"positions must have shape ({len(atoms)}, 3), got "
                         f"{positions.shape}: set them with atoms.set_positions(...)")
    return positions


def _check_parameters(p):
    if _real("k", p.get("k")) <= 0.0:
        raise ValueError(f"k must be positive, got {p['k']}")
    if _real("alpha", p.get("alpha")) <= 1.0:
        raise ValueError(f"alpha must be > 1 (the force must vanish at contact), got {p['alpha']}")
    if p.get("skin") is not None and _real("skin", p["skin"]) < 0.0:
        raise ValueError(f"skin must be >= 0, got {p['skin']}")
    if p.get("radii") is not None:
        radii = p["radii"]
        if isinstance(radii, (str, bytes)):
            raise TypeError("radii must be an array of numbers, not a string")
        radii = _real_array("radii", radii)
        if radii.ndim > 1:
            raise ValueError(f"radii must be one number or a 1D array (one per disc), got "
                             f"shape {radii.shape}")
        _check_radii(radii)


def _check_radii(radii):
    if not np.all(np.isfinite(radii)):
        raise ValueError("radii contain NaN or inf")
    if not np.all(radii > 0.0):
        raise ValueError("radii must be positive")

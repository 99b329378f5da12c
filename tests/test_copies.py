"""A copied calculator gives what a fresh one gives, by every copy route, and so does its original.

A calculator holding a cached list is copied (pickle, copy.deepcopy, copy.copy,
cloudpickle, an Atoms sent to a spawned process), then the copy's discs move
within the skin (the list is reused, not rebuilt) and every property is
compared with a fresh calculator's; the original moves on too.
"""
import copy
import multiprocessing
import pickle

import numpy as np
import pytest
from helpers import PROPERTIES, all_properties, assert_matches

from ase_granular import GranularCalculator, random_packing


def _pickled(atoms):
    return pickle.loads(pickle.dumps(atoms))


def _cloudpickled(atoms):
    cloudpickle = pytest.importorskip("cloudpickle")
    return cloudpickle.loads(cloudpickle.dumps(atoms))


def _deepcopied(atoms):
    return copy.deepcopy(atoms)


def _calculator_deepcopied(atoms):
    out = atoms.copy()
    out.calc = copy.deepcopy(atoms.calc)
    return out


def _calculator_copied(atoms):
    out = atoms.copy()
    out.calc = copy.copy(atoms.calc)
    return out


def _calculator_pickled(atoms):
    out = atoms.copy()
    out.calc = pickle.loads(pickle.dumps(atoms.calc))
    return out


ROUTES = [_pickled, _cloudpickled, _deepcopied, _calculator_deepcopied, _calculator_copied,
          _calculator_pickled]


def _cached(seed=2, n=30, tilt=0.0):
    atoms = random_packing(n, 0.9, tilt=tilt, seed=seed)
    atoms.calc = GranularCalculator()
    all_properties(atoms)                 # the list is built and the results cached
    return atoms


def _fresh(atoms):
    out = atoms.copy()
    out.calc = GranularCalculator(**{k: v for k, v in atoms.calc.parameters.items()
                                     if k in ("k", "alpha", "radii", "skin")})
    return all_properties(out)


def _moves(atoms, rng, count=4):
    """Small moves of a few discs (well within the skin)."""
    skin = atoms.calc.neighbour_list.skin
    for _ in range(count):
        p = atoms.get_positions()
        discs = rng.choice(len(atoms), size=3, replace=False)
        p[discs, :2] += rng.uniform(-0.1, 0.1, size=(3, 2)) * skin
        atoms.set_positions(p)
        yield


@pytest.mark.parametrize("route", ROUTES, ids=lambda f: f.__name__.strip("_"))
@pytest.mark.parametrize("seed,tilt", [(2, 0.0), (5, 0.3)])
def test_a_copy_moved_within_the_skin_is_a_fresh_calculator(route, seed, tilt):
    atoms = _cached(seed, tilt=tilt)
    copied = route(atoms)
    builds = copied.calc.neighbour_list.builds
    rng = np.random.default_rng(seed)
    assert_matches(all_properties(copied), _fresh(copied))          # before any move
    for _ in _moves(copied, rng):
        assert_matches(all_properties(copied), _fresh(copied), names=PROPERTIES)
    assert copied.calc.neighbour_list.builds == builds              # the list was reused
    for _ in _moves(atoms, rng):                                   # the original is intact
        assert_matches(all_properties(atoms), _fresh(atoms))


@pytest.mark.parametrize("route", ROUTES, ids=lambda f: f.__name__.strip("_"))
def test_the_pair_view_of_a_copy_follows_its_moves(route):
    """A consumer of the pair view (FIRE, Newton, the analysis) sees the copy's positions."""
    atoms = _cached()
    copied = route(atoms)
    view = copied.calc.pair_view(copied)             # no move yet: the copy's own view
    internal = view.rank_u[3]
    before = view.x_nc[internal].copy()
    p = copied.get_positions()
    p[3, :2] += 0.01
    copied.set_positions(p)
    moved = copied.calc.pair_view(copied)
    assert np.allclose(moved.x_nc[moved.rank_u[3]] - before, [0.01, 0.01], rtol=0, atol=1e-12)


def _forces_after_a_move(atoms):
    p = atoms.get_positions()
    p[3, :2] += 0.01
    atoms.set_positions(p)
    return atoms.get_forces()


def test_an_atoms_sent_to_a_spawned_process_and_moved_there_is_right():
    atoms = _cached()
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        got = pool.apply(_forces_after_a_move, (atoms,))
    local = atoms.copy()
    p = local.get_positions()
    p[3, :2] += 0.01
    local.set_positions(p)
    local.calc = GranularCalculator()
    np.testing.assert_allclose(got, local.get_forces(), rtol=0, atol=1e-13)

"""The newer protocols through the sweep engine: the jam's ``cell`` (fixed shape, or free
at the target pressure) in every workflow that jams, and the ``cyclic`` workflow
(jam, then :func:`ase_granular.cycles.cyclic_shear`).

Tiny packings (N = 16 and 32), run serially (``client="serial"``, no Dask)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import packing_summary
from ase_granular.certificate import VERDICTS, certify
from ase_granular.cycles import check_cycle_arguments, cyclic_shear
from ase_granular.shear import check_shear_arguments
from ase_granular.sweep import (PARAMETERS, WORKFLOWS, Sweep, checked_tasks, open_store,
                                run_sweep, spec, tasks)
from ase_granular.threads import threads

OLD_STORES = Path(__file__).parent / "data" / "sweep-store-0.1"


def _area(atoms):
    return abs(np.linalg.det(atoms.cell.array[:2, :2]))


def _cell_tolerance(figures, atoms):
    """FIRE's cell tolerance at fixed pressure, ``fmax sqrt(N) / A`` in stress, with a margin
    of 1.5 for the cell's deformation since the start (as jam's docstring states)."""
    return 1.5 * figures["fmax_tolerance"] * math.sqrt(len(atoms)) / _area(atoms)


def _packing(store, record):
    atoms = open_store(store).packing(record["id"])
    atoms.calc = GranularCalculator(alpha=record["params"]["alpha"])
    return atoms


# ------------------------------------------------------------------ the jam's cell
def test_every_workflow_that_jams_reads_the_cell_and_only_cyclic_the_cycles():
    for name in ("jam", "shear", "moduli", "cyclic"):
        assert "cell" in WORKFLOWS[name].parameters, name
    for name in ("jam", "shear", "moduli"):
        assert not {"amplitude", "cycles"} & set(WORKFLOWS[name].parameters), name
    assert {"amplitude", "cycles", "strain_step", "mode", "ensemble"} <= set(
        WORKFLOWS["cyclic"].parameters)
    assert PARAMETERS["cell"].choices == ("fixed", "free")
    assert PARAMETERS["cycles"].type is int and PARAMETERS["amplitude"].type is float
    # the defaults are a runnable cycle: the step divides the amplitude
    check_cycle_arguments(PARAMETERS["amplitude"].default, PARAMETERS["cycles"].default,
                          PARAMETERS["strain_step"].default)


def test_a_jam_sweep_over_the_cell_records_the_certificate_and_frees_the_shear_stress(tmp_path):
    """Free-cell records: verdict "jammed", |shear stress| and |pressure - target| within
    FIRE's cell tolerance, the cell's shape relaxed (tilted or stretched); fixed-shape
    records keep the square cell.  Every record's verdict is the certificate's of its
    stored packing, and its escapes a count."""
    store = tmp_path / "jam"
    sweep = Sweep("jam", {"cell": ["fixed", "free"], "n": [16, 32], "seed": [0, 1]})
    records = run_sweep(sweep, store, client="serial", progress=False)
    assert [r["status"] for r in records] == ["ok"] * 8
    for record, task in zip(records, sweep.tasks()):
        figures, p = record["figures"], task["pressure"]
        assert record["params"]["cell"] == task["cell"]
        atoms = _packing(store, record)
        assert len(atoms) == task["n"]
        assert figures["certificate"] in VERDICTS
        assert figures["certificate"] == certify(atoms, p).verdict
        assert isinstance(figures["escapes"], int) and figures["escapes"] >= 0
        assert "cell" not in figures and "rattlers" not in figures     # flat: numbers, verdict
        cell = atoms.cell.array[:2, :2]
        if task["cell"] == "free":
            tol = _cell_tolerance(figures, atoms)
            assert figures["certificate"] == "jammed", record
            assert abs(figures["shear_stress"]) < tol, (figures["shear_stress"], tol)
            assert abs(figures["pressure"] - p) < tol
            assert abs(cell[1, 0]) > 1e-6 or abs(cell[0, 0] / cell[1, 1] - 1) > 1e-6
        else:
            assert cell[1, 0] == 0.0 and cell[0, 0] == pytest.approx(cell[1, 1], rel=1e-12)
            assert abs(figures["pressure"] / p - 1) < 1e-2
    fixed = [r for r in records if r["params"]["cell"] == "fixed"]
    # a fixed-shape sweep is the sweep of before: the same tasks, the same ids
    before = Sweep("jam", {"n": [16, 32], "seed": [0, 1]}).tasks()
    assert [r["id"] for r in fixed] == [t["id"] for t in before]


def test_a_free_cell_jam_record_is_the_jam_of_the_same_packing():
    """The workflow is jam(atoms, p, cell=cell) on random_packing(n, phi0, ratio, seed):
    the record's figures are that jam's, to the last bit."""
    for seed in (2, 3):
        task = Sweep("jam", {"seed": [seed]}, {"n": 16, "cell": "free"}).tasks()[0]
        figures, atoms = tasks._WORKFLOW_FUNCTIONS["jam"](task)
        direct = random_packing(16, task["phi0"], ratio=task["ratio"], seed=seed)
        direct.calc = GranularCalculator(alpha=task["alpha"])
        summary = jam(direct, task["pressure"], cell="free")
        assert figures["certificate"] == summary["certificate"]
        for key in ("phi", "pressure", "shear_stress", "energy", "Z", "escapes", "steps"):
            assert figures[key] == summary[key], key
        assert np.array_equal(atoms.positions, direct.positions)
        assert np.array_equal(atoms.cell.array, direct.cell.array)


def test_a_store_of_an_earlier_version_holds_the_ids_of_todays_tasks():
    """The ids in a store written by ase-granular 0.1 (before mode, ensemble, cell,
    amplitude and cycles) are, as written, the ids of the same jam tasks today."""
    old = [json.loads(line)["id"]
           for line in (OLD_STORES / "jam" / "results.jsonl").read_text().splitlines()]
    today = Sweep("jam", {"seed": [0, 1], "pressure": [1e-2, 1e-3]}, {"n": 16}).tasks()
    assert len(old) == 4 and sorted(old) == sorted(t["id"] for t in today)
    explicit = Sweep("jam", {"seed": [0, 1], "pressure": [1e-2, 1e-3]},
                     {"n": 16, "cell": "fixed"}).tasks()
    assert [t["id"] for t in explicit] == [t["id"] for t in today]


# ------------------------------------------------------------------ the cyclic workflow
LIMIT_CYCLE = ("limit_cycle_reached", "limit_cycle_period", "limit_cycle_transient")


def _check_cyclic_record(record, task, atoms):
    figures = record["figures"]
    cycles = task["cycles"]
    assert figures["n_cycles"] == cycles
    assert isinstance(figures["limit_cycle_reached"], bool)
    if figures["limit_cycle_reached"]:
        period, transient = figures["limit_cycle_period"], figures["limit_cycle_transient"]
        assert 1 <= period <= cycles and 0 <= transient <= cycles - period
    else:
        assert figures["limit_cycle_period"] is None is figures["limit_cycle_transient"]
    per_cycle = figures["msd_per_cycle"]
    assert len(per_cycle) == cycles + 1 and per_cycle[0] == 0.0
    assert all(m >= 0 for m in per_cycle) and figures["msd"] >= 0
    assert figures["final_msd_per_cycle"] == per_cycle[-1]
    summary = packing_summary(atoms)              # the stored packing is the final state
    for key, value in summary.items():
        assert figures[f"final_{key}"] == pytest.approx(value, rel=1e-9, abs=1e-15), key


def test_a_cyclic_sweep_over_two_amplitudes_records_the_limit_cycle(tmp_path):
    """Run serially; each record is what cyclic_shear gives on the jam of the same packing
    (the limit cycle, the MSD) on one thread, as every sweep task runs, and its final summary
    that of the stored packing."""
    store = tmp_path / "cyclic"
    sweep = Sweep("cyclic", {"amplitude": [0.02, 0.1]},
                  {"n": 16, "seed": 4, "cycles": 4, "strain_step": 0.01})
    records = run_sweep(sweep, store, client="serial", progress=False)
    assert [r["status"] for r in records] == ["ok", "ok"], records
    for record, task in zip(records, sweep.tasks()):
        assert record["params"]["amplitude"] == task["amplitude"]
        _check_cyclic_record(record, task, _packing(store, record))
        atoms = random_packing(16, task["phi0"], ratio=task["ratio"], seed=4)
        atoms.calc = GranularCalculator(alpha=task["alpha"])
        with threads(1):
            jam(atoms, task["pressure"])
            direct = cyclic_shear(atoms, task["amplitude"], 4, 0.01)
        figures = record["figures"]
        assert figures["limit_cycle_reached"] == direct.limit_cycle.reached
        assert figures["limit_cycle_period"] == direct.limit_cycle.period
        assert figures["limit_cycle_transient"] == direct.limit_cycle.transient
        assert figures["msd"] == direct.msd[-1]
        assert figures["msd_per_cycle"] == direct.msd_per_cycle.tolist()
    assert records[0]["id"] != records[1]["id"]
    again = run_sweep(sweep, store, client="serial", progress=False)   # nothing computed
    assert again == records


@pytest.mark.parametrize("mode", ["simple", "pure"])
def test_a_cyclic_sweep_at_fixed_pressure_holds_the_jams_target(tmp_path, mode):
    """ensemble="pressure": the cycles run at the jam's target pressure (the final
    pressure within FIRE's cell tolerance of it), from a fixed-shape or a free-cell jam."""
    store = tmp_path / mode
    sweep = Sweep("cyclic", {"cell": ["fixed", "free"], "pressure": [1e-3, 1e-2]},
                  {"n": 16, "seed": 1, "cycles": 2, "amplitude": 0.02, "mode": mode,
                   "ensemble": "pressure"})
    records = run_sweep(sweep, store, client="serial", progress=False)
    assert [r["status"] for r in records] == ["ok"] * 4, records
    for record, task in zip(records, sweep.tasks()):
        atoms = _packing(store, record)
        _check_cyclic_record(record, task, atoms)
        figures = record["figures"]
        assert abs(figures["final_pressure"] - task["pressure"]) < _cell_tolerance(figures,
                                                                                   atoms)
        assert figures["final_fmax"] < figures["fmax_tolerance"]
        if task["cell"] == "free":
            assert figures["certificate"] == "jammed"


# ------------------------------------------------------------------ refused up front
def _own_error(check, *args):
    with pytest.raises((ValueError, TypeError)) as own:
        check(*args)
    return str(own.value)


BAD_CYCLES = [  # (fixed parameters, the names check_task prefixes)
    ({"amplitude": 0.0}, "amplitude, cycles, strain_step"),
    ({"amplitude": -0.05}, "amplitude, cycles, strain_step"),
    ({"amplitude": 0.05, "strain_step": 0.03}, "amplitude, cycles, strain_step"),
    ({"amplitude": 0.01, "strain_step": 0.02}, "amplitude, cycles, strain_step"),
    ({"cycles": 0}, "amplitude, cycles, strain_step"),
    ({"cycles": -3}, "amplitude, cycles, strain_step"),
    ({"amplitude": 0.5, "strain_step": 1e-7, "cycles": 2}, "amplitude, cycles, strain_step"),
]


@pytest.mark.parametrize("fixed,names", BAD_CYCLES)
def test_a_bad_cyclic_task_is_refused_before_any_work_with_the_workflows_error(
        tmp_path, monkeypatch, fixed, names):
    def computed(task):
        raise AssertionError("a task ran")
    monkeypatch.setitem(tasks._WORKFLOW_FUNCTIONS, "cyclic", computed)
    task = dict(spec.DEFAULTS, **fixed)
    own = _own_error(check_cycle_arguments, task["amplitude"], task["cycles"],
                     task["strain_step"])
    store = tmp_path / "store"
    with pytest.raises(ValueError) as refused:
        run_sweep(Sweep("cyclic", {"seed": [0, 1]}, dict(fixed, n=16)), store,
                  client="serial", progress=False)
    assert str(refused.value) == f"{names}: {own}"
    assert not store.exists()


@pytest.mark.parametrize("name,bad", [("amplitude", math.nan), ("amplitude", math.inf),
                                      ("cycles", 2.5), ("cycles", True), ("strain_step", 0.0)])
def test_a_cyclic_task_that_bypassed_the_sweeps_reading_is_refused_by_check_task(name, bad):
    """A task dict built by hand (NaN amplitude, a float or bool cycles): check_task gives
    cyclic_shear's own error, named by the sweep's parameters."""
    task = Sweep("cyclic", {"seed": [0]}).tasks()[0]
    task[name] = bad
    own = _own_error(check_cycle_arguments, task["amplitude"], task["cycles"],
                     task["strain_step"])
    with pytest.raises(ValueError) as refused:
        tasks.check_task(task)
    assert str(refused.value) == f"amplitude, cycles, strain_step: {own}"


@pytest.mark.parametrize("workflow", ["shear", "cyclic"])
@pytest.mark.parametrize("mode,ensemble", [("shear", "volume"), ("Pure", "pressure"),
                                           ("simple", "npt"), (None, "volume")])
def test_a_bad_mode_or_ensemble_is_refused_by_check_task_with_the_shears_error(workflow, mode,
                                                                               ensemble):
    task = Sweep(workflow, {"seed": [0]}).tasks()[0]
    task.update(mode=mode, ensemble=ensemble)
    own = _own_error(check_shear_arguments, mode, ensemble,
                     1e-3 if ensemble == "pressure" else None)
    with pytest.raises(ValueError) as refused:
        tasks.check_task(task)
    assert str(refused.value) == f"mode, ensemble: {own}"


@pytest.mark.parametrize("workflow", sorted(WORKFLOWS))
@pytest.mark.parametrize("bad", ["Free", "", None, 1.0])
def test_a_bad_cell_is_refused_by_the_sweep_and_by_check_task(workflow, bad):
    with pytest.raises(ValueError, match=r"fixed\['cell'\] = .*cell must be one of 'fixed', "
                                         r"'free'"):
        Sweep(workflow, {"seed": [0]}, {"cell": bad})
    task = Sweep(workflow, {"seed": [0]}).tasks()[0]
    task["cell"] = bad
    with pytest.raises(ValueError, match=r"^cell: cell must be 'fixed' or 'free', got "):
        tasks.check_task(task)
    # jam itself gives the same error, before any work
    atoms = random_packing(8, 0.85, seed=0)
    atoms.calc = GranularCalculator()
    with pytest.raises(ValueError, match=r"cell must be 'fixed' or 'free', got "):
        jam(atoms, 1e-3, cell=bad)


def test_every_good_combination_of_mode_ensemble_and_cell_is_runnable():
    sweep = Sweep("cyclic", {"mode": ["simple", "pure"], "ensemble": ["volume", "pressure"],
                             "cell": ["fixed", "free"], "amplitude": [0.02, 0.05]})
    assert len({t["id"] for t in checked_tasks(sweep)}) == 16

"""Sweep inputs at their limits: a timeout of any length, a grid of any size."""
import select
import time

import pytest

from ase_granular import sweep
from ase_granular.sweep import Sweep, run_sweep, spec, tasks


@pytest.mark.parametrize("timeout", [3e6, 1e10, 1e300])
def test_a_timeout_beyond_a_poll_s_range_means_no_practical_limit(tmp_path, timeout):
    """``poll`` takes milliseconds as a C int (24.8 days): a longer timeout waits in turns."""
    records = run_sweep(Sweep("jam", {"seed": [0, 1]}, {"n": 8}), tmp_path, client="serial",
                        progress=False, timeout=timeout)
    assert [r["status"] for r in records] == ["ok", "ok"]


def test_a_long_wait_polls_in_turns_and_still_sees_its_deadline(monkeypatch):
    """Each poll asks for at most the C int's milliseconds; the deadline ends the wait."""
    asked = []

    class Poller:
        def poll(self, ms):
            asked.append(ms)
            return [] if len(asked) < 3 else [(0, select.POLLIN)]

    assert tasks._wait_readable(Poller(), time.monotonic() + 1e12)
    assert asked == [tasks._LONGEST_POLL_MS] * 3
    assert not tasks._wait_readable(Poller(), time.monotonic() - 1.0)


class Counted:
    """A parameter value that counts its comparisons (equal values hash alike)."""

    comparisons = 0

    def __init__(self, value):
        self.value = value

    def __eq__(self, other):
        Counted.comparisons += 1
        return isinstance(other, Counted) and self.value == other.value

    def __hash__(self):
        return hash(self.value)

    def __repr__(self):
        return f"Counted({self.value})"


@pytest.mark.parametrize("n", [1000, 4000])
def test_the_repeated_value_check_is_linear_in_the_grid(monkeypatch, n):
    """Reading a grid of n values compares O(n) pairs, not O(n^2) (1e6 seeds would take
    most of an hour): counted on values that count their own comparisons."""
    monkeypatch.setattr(spec, "_check_parameter", lambda name, value, where: value)
    Counted.comparisons = 0
    Sweep("jam", {"seed": [Counted(i) for i in range(n)]})
    assert Counted.comparisons <= n
    with pytest.raises(ValueError, match=r"repeats Counted\(7\)"):
        Sweep("jam", {"seed": [Counted(i) for i in range(n)] + [Counted(7)]})


def test_the_repeat_check_treats_an_int_and_a_float_of_one_value_as_one():
    with pytest.raises(ValueError, match="repeats 2"):
        Sweep("jam", {"alpha": [2, 2.0]})
    assert sweep.Sweep("jam", {"alpha": [2, 2.5]}).grid["alpha"] == [2, 2.5]


@pytest.mark.parametrize("workflow,name,value", [
    ("shear", "seed", -5), ("shear", "strain_step", 1e-300), ("shear", "strain_step", 0.0),
    ("shear", "max_strain", -0.1), ("jam", "n", -3), ("jam", "phi0", 0.0),
    ("moduli", "ratio", -1.4), ("jam", "alpha", 1.0), ("moduli", "pressure", 0.0)])
def test_an_unrunnable_parameter_is_refused_before_any_work_naming_it(tmp_path, workflow,
                                                                      name, value):
    """Every workflow's own argument check runs on every task before the sweep starts:
    a value it would refuse is a ValueError naming the parameter (a user's error, exit 2
    from the command line), not a failed task, and nothing is written."""
    fixed = {"n": 8}
    if workflow == "shear":
        fixed.update(max_strain=0.01, strain_step=1e-3)
    fixed[name] = value
    store = tmp_path / "store"
    with pytest.raises(ValueError, match=name):
        run_sweep(Sweep(workflow, {"seed": [0, 1]} if name != "seed" else {"alpha": [2.0]},
                        fixed), store, client="serial", progress=False)
    assert not store.exists()


def test_a_sweep_file_with_an_unrunnable_value_exits_2_in_one_line(tmp_path):
    import subprocess
    import sys
    path = tmp_path / "s.toml"
    path.write_text('workflow = "jam"\n[grid]\nseed = [0, 1]\n[fixed]\nn = -3\n')
    done = subprocess.run([sys.executable, "-m", "ase_granular.cli", "sweep", str(path),
                           "--serial"], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert "n must be a positive integer, got -3" in line, line
    assert not (tmp_path / "s").exists()

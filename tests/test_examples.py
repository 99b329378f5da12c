"""Every example runs after the README's first command, at its smallest configuration.

The README's first command installs the ``examples`` extra (matplotlib, tqdm);
an example that needs more (Dask for a sweep on workers) says so up front, in
one line naming the extra, with exit code 2, and checks its arguments before
any work.  Each example runs here as a user runs it (a fresh ``python``, an
empty folder, ``--out`` inside it), at sizes that take seconds.
"""
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import numpy as np
from helpers import png_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ROOT = EXAMPLES.parent
#: a guard against a hung run, not a timing assertion
HANG_SECONDS = 900

SMALLEST = {
    "shear.py": (["--n", "32", "--max-strain", "4e-3", "--step", "2e-3", "--no-progress"],
                 ["packing.png", "stress_strain.png"]),
    "jam.py": (["--n", "16", "--pressures", "1e-2", "1e-3"], []),
    "jamming_scaling.py": (["--n", "16", "--packings", "2", "--p-min", "1e-4",
                            "--no-progress"], []),
    "vdos.py": (["--n", "32", "--packings", "1", "--p-min", "1e-3",
                 "--vdos-pressures", "1e-2"], []),
    "phi_j_distribution.py": (["--serial", "--sizes", "8", "16", "--seeds", "3",
                               "--no-progress"], ["phi_j_distribution.png", "summary.json"]),
    "bad_apples.py": (["--sizes", "16", "--seeds", "2", "--pressures", "1e-3", "1e-2"],
                      ["bad_apples.png", "summary.json"]),
    "friction.py": (["--quick", "--no-progress"], ["friction.png", "summary.json"]),
    "memory.py": (["--quick"], ["memory.png", "summary.json"]),
    "forces_and_gaps.py": (["--quick", "--bootstrap", "20"],
                           ["forces_and_gaps.png", "summary.json"]),
    "quasi_localised.py": (["--quick", "--bootstrap", "20"],
                           ["quasi_localised.png", "summary.json"]),
    "deep_jamming.py": (["--quick", "--no-progress"], ["deep_jamming.png", "summary.json"]),
}


def run(args, cwd, env=None):
    environment = dict(os.environ, MPLBACKEND="Agg",
                       PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    environment.update(env or {})
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=HANG_SECONDS, env=environment)


def test_every_example_has_a_smallest_configuration():
    assert set(SMALLEST) == {p.name for p in EXAMPLES.glob("*.py")}


@pytest.mark.parametrize("example", sorted(SMALLEST))
def test_each_example_runs_at_its_smallest_configuration(tmp_path, example):
    arguments, pictures = SMALLEST[example]
    out = tmp_path / "out"
    result = run([str(EXAMPLES / example), *arguments, "--out", str(out)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    written = {p.name for p in out.rglob("*") if p.is_file()}
    assert written, f"{example} wrote nothing into {out}"
    assert set(pictures) <= written, written
    for picture in out.rglob("*.png"):              # each says what made it
        stamp = png_text(picture).get("Stamp", "")
        assert stamp.startswith("ase-granular ") and f"python {example}" in stamp, stamp


@pytest.mark.parametrize("sizes", [["--sizes", "power", "--polydispersity", "0.23"],
                                   ["--sizes", "lognormal"]])
def test_the_jamming_scaling_of_polydisperse_discs_runs_and_says_what_it_drew(tmp_path, sizes):
    out = tmp_path / "out"
    result = run([str(EXAMPLES / "jamming_scaling.py"), "--n", "16", "--packings", "2",
                  "--p-min", "1e-4", "--alphas", "2", "--no-progress", *sizes,
                  "--out", str(out)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    (summary,) = json.loads((out / "summary.json").read_text())
    assert summary["sizes"] == sizes[1]
    assert summary["polydispersity"] == (0.23 if len(sizes) > 2 else 0.2)   # 0.2 by default
    assert 0.7 < summary["phi_J_mean"] < 0.95
    assert summary["phi_J_sem"] == pytest.approx(summary["phi_J_std"] / np.sqrt(2))


def test_a_sweep_example_without_dask_says_which_extra_in_one_line(tmp_path):
    """Dask hidden (a ``dask`` module that cannot be imported): the example refuses
    before any work, naming the extra and the option that runs without it."""
    blocker = tmp_path / "blocked"
    blocker.mkdir()
    (blocker / "dask.py").write_text("raise ImportError('No module named dask (hidden)')\n")
    result = run([str(EXAMPLES / "phi_j_distribution.py"), "--out", str(tmp_path / "o")],
                 cwd=tmp_path,
                 env={"PYTHONPATH": os.pathsep.join([str(blocker), str(ROOT)])})
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert "ase-granular[distributed]" in line and "--serial" in line, line
    assert not (tmp_path / "o" / "sweep").exists()       # refused before any work


@pytest.mark.parametrize("arguments", [["--sizes", "64"], ["--seeds", "2"],
                                       ["--sizes", "64", "64", "--seeds", "5"]])
def test_the_analysis_needs_are_checked_before_the_sweep(tmp_path, arguments):
    result = run([str(EXAMPLES / "phi_j_distribution.py"), "--serial", *arguments,
                  "--out", str(tmp_path / "o")], cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert "at least 2 sizes and 3 seeds" in line, line
    assert not (tmp_path / "o" / "sweep").exists()


def load_example(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("a", [0.0, 0.5, 0.9])
def test_block_standard_error_counts_the_correlation(a):
    """An AR(1) series x_t = a x_{t-1} + noise: the standard error of its mean is the
    naive one times sqrt((1 + a) / (1 - a)); block averaging finds it (within the
    scatter of the estimate), and its inefficiency is about (1 + a) / (1 - a)."""
    friction = load_example("friction")
    rng = np.random.default_rng(7)
    n, trials = 4096, 40
    estimates, means = [], []
    for _ in range(trials):
        noise = rng.standard_normal(n)
        x = np.empty(n)
        x[0] = noise[0] / np.sqrt(1 - a * a)
        for t in range(1, n):
            x[t] = a * x[t - 1] + noise[t]
        estimates.append(friction.block_standard_error(x))
        means.append(x.mean())
    exact = np.sqrt((1 + a) / (1 - a) / (1 - a * a) / n)   # variance 1/(1-a^2) per value
    se = np.mean([e[0] for e in estimates])
    assert 0.8 * exact < se < 1.3 * exact, (se, exact)
    assert 0.7 * exact < np.std(means) < 1.3 * exact        # the exact value is right
    inefficiency = np.mean([e[1] for e in estimates])
    assert 0.7 * (1 + a) / (1 - a) < inefficiency < 1.4 * (1 + a) / (1 - a)


def test_block_standard_error_refuses_a_short_series():
    friction = load_example("friction")
    with pytest.raises(ValueError, match="at least 16 values"):
        friction.block_standard_error(np.arange(10.0))


def test_friction_quick_holds_the_pressure_and_the_quasistatic_limit(tmp_path):
    """The quick run sheared at fixed pressure: the pressure stays at the target, phi
    floats in the jammed range, and a 4 times smaller strain step over the same stretch
    gives the same mean mu and phi within their standard errors."""
    out = tmp_path / "out"
    result = run([str(EXAMPLES / "friction.py"), "--quick", "--no-progress", "--out", str(out)],
                 cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    (line,) = summary["table"]
    assert line["pressure_error"] < 1e-3
    (run_,) = summary["runs"]
    assert all(0.80 < phi < 0.90 for phi in run_["phi"])
    assert abs(run_["phi"][0] - line["phi_jam"]) < 1e-12
    (check,) = summary["step_checks"]
    assert check["compared_strains"] > 10 and check["steps"] == 4 * (check["compared_strains"] - 1)
    for key in ("mu", "phi"):
        one, other = check["step"][key], check["check_step_run"][key]
        assert abs(one["mean"] - other["mean"]) < 3 * np.hypot(one["se"], other["se"]), key
    assert summary["markdown"].count("\n") == 2          # head, rule, one pressure


@pytest.mark.parametrize("arguments, message", [
    (["--window", "0.5", "0.2"], "--window"),
    (["--check-step", "3e-4"], "divide it"),
    (["--window", "0.09", "0.1"], "too few"),
])
def test_friction_refuses_bad_windows_and_steps(tmp_path, arguments, message):
    result = run([str(EXAMPLES / "friction.py"), "--quick", *arguments,
                  "--out", str(tmp_path / "o")], cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert message in line, line
    assert not (tmp_path / "o").exists()


def test_quasi_localised_quick_counts_the_modes_below_the_phonon(tmp_path):
    """The quick run: every packing's modes, as many as the law of inertia counts below
    --show times its omega_ph, are stable and lie below it; omega_ph is the one formula
    (2 pi / L) sqrt(G / rho) with the size's one G; the table's counts are those modes
    below the cut, their participation ratios in (1/N', 1]."""
    out = tmp_path / "out"
    result = run([str(EXAMPLES / "quasi_localised.py"), "--quick", "--bootstrap", "20",
                  "--out", str(out)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n"] == [64] and summary["pressure"] == 1e-2
    (line,) = summary["table"]
    rows = summary["packings"]["64"]
    assert line["packings"] == len(rows) > 0
    show = 1.5
    below = 0
    for row in rows:
        f = np.asarray(row["frequencies"])
        e = np.asarray(row["participation"])
        assert np.all(np.diff(f) >= 0) and np.all(f > 0) and np.all(f < show * row["omega_ph"])
        assert np.all(e > 1.0 / row["n_backbone"]) and np.all(e <= 1.0)
        g = (row["omega_ph"] / (2 * np.pi)) ** 2 * row["n_backbone"]    # G = rho (omega L / 2 pi)^2
        assert abs(g / line["G_ensemble"] - 1) < 1e-9
        below += row["below_cut"]
    assert line["modes"] == below
    assert np.isfinite(line["beta"]) and line["beta_low"] <= line["beta_high"]


def test_quasi_localised_refuses_a_window_above_the_cut(tmp_path):
    result = run([str(EXAMPLES / "quasi_localised.py"), "--quick", "--window", "0.3,0.9",
                  "--out", str(tmp_path / "o")], cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert "--window" in line and "--cut" in line, line
    assert not (tmp_path / "o").exists()

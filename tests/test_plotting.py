"""The pictures say what they show: legends, units, and fit lines that are the fits."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from ase_granular import GranularCalculator, jam, random_packing
from ase_granular.analysis import mean_diameter
from ase_granular.plotting import plot_packing, plot_stress_strain

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def jammed():
    atoms = random_packing(32, 0.86, seed=2)
    atoms.calc = GranularCalculator(alpha=2.5)
    jam(atoms, 1e-2)
    return atoms


def _records():
    return [{"strain": s, "shear_stress": 1e-3 * s, "pressure": 1e-2, "Z_stable": 4.1}
            for s in (0.0, 0.01, 0.02)]


def test_packing_legend_names_colours_and_force_widths(jammed):
    from ase_granular.analysis import contact_network
    fig = plot_packing(jammed)
    legend = fig.axes[0].get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[:3] == ["small disc", "large disc", "rattler (< 3 contacts)"]
    assert legend.get_title().get_text() == "line width ∝ contact force"
    # forces in the model's unit k d**(alpha - 1): here alpha = 2.5
    unit = 1.0 * mean_diameter(jammed) ** 1.5
    largest = contact_network(jammed).force.max() / unit
    assert labels[3] == rf"contact force {largest:.2g} $k\langle d\rangle^{{1.5}}$ (largest)"
    assert labels[4] == rf"contact force {largest / 2:.2g} $k\langle d\rangle^{{1.5}}$"
    widths = [h.get_linewidth() for h in legend.legend_handles[3:]]
    assert widths == [4.0, 2.0]
    assert plot_packing(jammed, legend=False).axes[0].get_legend() is None


def test_stress_strain_axes_carry_units(jammed):
    raw = plot_stress_strain(_records())
    assert [ax.get_ylabel() for ax in raw.axes[:2]] == [
        r"shear stress $\tau$ (energy / area)", r"pressure $p$ (energy / area)"]
    assert raw.axes[-1].get_xlabel() == r"shear strain $\gamma$ (dimensionless)"

    scaled = plot_stress_strain(_records(), packing=jammed)   # k d**(alpha - 2), alpha 2.5
    unit = mean_diameter(jammed) ** 0.5
    assert scaled.axes[0].get_ylabel() == r"shear stress $\tau$ / $k\langle d\rangle^{0.5}$"
    np.testing.assert_allclose(scaled.axes[0].lines[0].get_ydata(),
                               [1e-3 * s / unit for s in (0.0, 0.01, 0.02)], rtol=1e-15)
    np.testing.assert_allclose(scaled.axes[2].lines[0].get_ydata(), [4.1] * 3)  # Z unscaled

    harmonic = random_packing(16, 0.9, seed=0)
    harmonic.calc = GranularCalculator()
    assert plot_stress_strain(_records(), packing=harmonic).axes[1].get_ylabel() == \
        r"pressure $p$ / $k$"
    custom = plot_stress_strain(_records(), stress_unit=(2.0, "MPa"))
    assert custom.axes[0].get_ylabel() == r"shear stress $\tau$ / MPa"


def test_stress_unit_errors_name_the_fix():
    bare = random_packing(16, 0.9, seed=0)
    with pytest.raises(TypeError, match="GranularCalculator attached"):
        plot_stress_strain(_records(), packing=bare)
    with pytest.raises(TypeError, match="pass it as packing=atoms"):
        plot_stress_strain(_records(), stress_unit=bare)
    with pytest.raises(ValueError, match="not both"):
        plot_stress_strain(_records(), packing=bare, stress_unit=(1.0, "k"))
    with pytest.raises(ValueError, match="positive finite"):
        plot_stress_strain(_records(), stress_unit=(0.0, "nothing"))


# ------------------------------------------------------------------ examples/phi_j_distribution.py
def _example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_width_fit_is_the_weighted_fit_with_its_standard_error():
    example = _example("phi_j_distribution")
    rng = np.random.default_rng(0)
    # samples with an exact standard deviation 0.02 (N / 32)**-0.5
    phi = {}
    for n in (32, 64, 128, 256):
        z = rng.standard_normal(20)
        z = (z - z.mean()) / z.std(ddof=1)
        phi[n] = 0.84 + 0.02 * (n / 32) ** -0.5 * z
    fit = example.width_fit(phi)
    assert fit["omega"] == pytest.approx(0.5, abs=1e-12)
    assert np.exp(fit["log_prefactor"]) * 32 ** -0.5 == pytest.approx(0.02, rel=1e-12)
    x = np.log([32, 64, 128, 256])
    assert fit["omega_se"] == pytest.approx(1 / np.sqrt(38 * np.sum((x - x.mean()) ** 2)))
    with pytest.raises(ValueError, match="at least 2 sizes with 3 or more"):
        example.width_fit({32: phi[32], 64: phi[64][:2]})


def test_phi_j_report_warns_when_the_seeds_are_too_few(tmp_path, capsys):
    example = _example("phi_j_distribution")
    rng = np.random.default_rng(1)
    few = {n: 0.84 + 0.01 * (n / 64) ** -0.55 * rng.standard_normal(20) for n in (64, 128, 256)}
    example.report(few, tmp_path)
    out, err = capsys.readouterr()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["omega_se"] == pytest.approx(0.166, abs=0.001)   # 20 seeds: +-0.17
    assert f"Omega = {summary['omega']:.2f} +- 0.17" in out
    assert "warning: 20 packings per size are too few" in err
    assert (tmp_path / "phi_j_distribution.png").stat().st_size > 0

    many = {n: 0.84 + 0.01 * (n / 64) ** -0.55 * rng.standard_normal(400)
            for n in (64, 128, 256)}
    example.report(many, tmp_path)
    assert "warning" not in capsys.readouterr().err

"""Every ```python block of README.md runs as printed, alone, in an empty folder.

Each block is a whole script: it defines every name it uses (imports
included), so that a reader can copy any one of them.  Each is run by a fresh
``python`` in a new empty temporary folder (the checkout first on
``PYTHONPATH``).  Nothing is shrunk or patched: the sizes printed in the
README are the sizes that run, so they are kept small (the README's blocks run
in about 30 s once the numba cache is warm).  A block passes when it exits
with status 0 and every file it names (a string ending in ``.csv``,
``.jsonl``, ``.png``, ``.extxyz``, ``.xyz``, ``.jbb``, ``.traj`` or ``.db``)
exists afterwards.

The writers create their parent folders (``ase_granular.io.writable_path``),
which the Workflows block relies on: the last tests here check that for each
writer that takes a path.
"""
import ast
import builtins
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)
WRITTEN_SUFFIXES = (".csv", ".jsonl", ".png", ".extxyz", ".xyz", ".jbb", ".traj", ".db")
#: a guard against a hung run, not a timing assertion
HANG_SECONDS = 600


def python_blocks(markdown):
    """The ```python blocks of ``markdown``, in order, as printed."""
    return FENCE.findall(markdown)


def free_names(source):
    """Names that ``source`` reads but neither binds nor imports (builtins excluded)."""
    tree = ast.parse(source)
    bound, loaded = set(dir(builtins)), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            (loaded if isinstance(node.ctx, ast.Load) else bound).add(node.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            bound.update((alias.asname or alias.name).split(".")[0] for alias in node.names)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            bound.add(node.name)
        elif isinstance(node, ast.arg):
            bound.add(node.arg)
        elif isinstance(node, ast.ExceptHandler) and node.name:
            bound.add(node.name)
    return loaded - bound


def written_files(source):
    """The file names ``source`` spells out as string literals (those it writes)."""
    return sorted({node.value for node in ast.walk(ast.parse(source))
                   if isinstance(node, ast.Constant) and isinstance(node.value, str)
                   and node.value.endswith(WRITTEN_SUFFIXES)})


BLOCKS = python_blocks(README.read_text())


# ------------------------------------------------------------------ each block alone
def test_readme_has_python_blocks_and_each_is_self_contained():
    assert len(BLOCKS) >= 2, "README.md lost its ```python blocks"
    for place, block in enumerate(BLOCKS, 1):
        assert free_names(block) == set(), (
            f"README python block {place} uses names it never defines (each block must run "
            f"alone): {sorted(free_names(block))}")


def test_free_names_and_written_files():
    assert free_names("from math import pi\nx = pi\n") == set()
    assert free_names("print(x * 2)\n") == {"x"}
    assert free_names("import os\nprint(os.sep, [y for y in 'ab'], len)\n") == set()
    markdown = "text\n```python\nx = 1\n```\n\n```toml\nn = 1\n```\n```python\ny = 2\n```\n"
    assert python_blocks(markdown) == ["x = 1\n", "y = 2\n"]
    assert written_files('write("out/a.csv"); plot("b.png"); name = "c.txt"') == \
        ["b.png", "out/a.csv"]


# ------------------------------------------------------------------ the README, as printed
@pytest.mark.parametrize("script", BLOCKS, ids=[f"block{i}" for i in range(1, len(BLOCKS) + 1)])
def test_readme_block_runs_alone_as_printed_in_an_empty_folder(script, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=HANG_SECONDS)
    assert done.returncode == 0, (f"README block failed in an empty folder:\n{script}\n"
                                  f"--- stderr ---\n{done.stderr[-3000:]}")
    for name in written_files(script):
        assert (tmp_path / name).is_file(), f"the README block should have written {name}"
        assert (tmp_path / name).stat().st_size > 0, f"{name} is empty"


# ------------------------------------------------------------------ writers make their folders
@pytest.fixture
def packing():
    from ase_granular import GranularCalculator, random_packing
    atoms = random_packing(16, 0.9, seed=3)
    atoms.calc = GranularCalculator()
    return atoms


def test_record_writer_creates_parent_folders(tmp_path):
    from ase_granular.io import RecordWriter, read_records
    for name in ("a/b/records.csv", "c/d/records.jsonl"):
        with RecordWriter(tmp_path / name) as writer:
            writer.write({"step": 0, "strain": 0.5})
        assert read_records(tmp_path / name) == [{"step": 0, "strain": 0.5}]


def test_write_packing_and_jambashbulk_create_parent_folders(tmp_path, packing):
    from ase_granular.io import read_packing, write_jambashbulk, write_packing
    write_packing(tmp_path / "x" / "y" / "p.extxyz", packing)
    back = read_packing(tmp_path / "x" / "y" / "p.extxyz")
    np.testing.assert_array_equal(back.positions, packing.positions)
    write_jambashbulk(str(tmp_path / "z" / "p.jbb"), packing)
    assert (tmp_path / "z" / "p.jbb").stat().st_size > 0


def test_writable_path_refuses_a_file_where_a_folder_should_be(tmp_path):
    from ase_granular.io import RecordWriter, writable_path
    (tmp_path / "taken").write_text("a file")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        writable_path(tmp_path / "taken" / "records.csv")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        RecordWriter(tmp_path / "taken" / "sub" / "records.csv")
    assert writable_path(tmp_path / "new" / "r.csv") == tmp_path / "new" / "r.csv"
    assert (tmp_path / "new").is_dir()


def test_quasistatic_shear_records_and_plots_into_new_folders(tmp_path, packing):
    from ase_granular import jam, quasistatic_shear
    from ase_granular.io import read_records
    from ase_granular.plotting import plot_packing, plot_stress_strain
    jam(packing, 1e-2)
    records = quasistatic_shear(packing, 2e-3, 1e-3, records=tmp_path / "out" / "r.jsonl",
                                progress=False)
    assert [r["step"] for r in read_records(tmp_path / "out" / "r.jsonl")] == [0, 1, 2]
    plot_packing(packing, tmp_path / "figs" / "a" / "packing.png")
    plot_stress_strain(records, str(tmp_path / "figs" / "b" / "stress_strain.png"))
    assert (tmp_path / "figs" / "a" / "packing.png").stat().st_size > 0
    assert (tmp_path / "figs" / "b" / "stress_strain.png").stat().st_size > 0


def test_quasistatic_shear_bad_records_path_fails_before_any_relaxation(tmp_path, packing):
    from ase_granular import quasistatic_shear
    (tmp_path / "taken").write_text("a file")
    calls = []
    with pytest.raises(ValueError, match="is a file, not a folder"):
        quasistatic_shear(packing, 1e-2, 1e-3, fmax=1e-6, progress=False,
                          records=tmp_path / "taken" / "r.csv",
                          callback=lambda record, atoms: calls.append(record))
    assert calls == []

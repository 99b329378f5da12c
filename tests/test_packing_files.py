"""Packing files (extxyz): what the header can carry is written and read back exactly,
and what it cannot is refused naming the fix."""
import ase.io
import numpy as np
import pytest
from ase import Atoms

from ase_granular import GranularCalculator, random_packing
from ase_granular.io import read_packing, write_packing


def _small_packing():
    atoms = random_packing(6, 0.6, seed=4)
    atoms.arrays["radius"] *= 1.0 + 1e-9 * np.arange(6)
    return atoms


@pytest.mark.parametrize("key,value", [
    ("note", "line one\nline two"),          # ends the header: the file cannot be read
    ("note", "a\r\nb"),
    ("note", "tab\tseparated"),              # splits the item in two
    ("path", "C:\\data\\p.extxyz"),          # backslashes are escapes
    ("note", ""),                            # swallows the next item
    ("note", None),                          # comes back as True
    ("version", "1.5"),                      # comes back as a float
    ("flag", "T"),                           # comes back as a bool
    ("k=ey", 1.0),                           # splits the key
    ("energy", 1.0),                         # taken by the reader as a calculator result
    ("z", 1j),                               # skipped by ASE's writer
])
def test_write_packing_refuses_info_the_header_cannot_carry(tmp_path, key, value):
    atoms = _small_packing()
    atoms.info.update(target_pressure=1e-3, **{key: value})
    path = tmp_path / "p.extxyz"
    with pytest.raises(ValueError, match=rf"atoms\.info\[{key!r}\]".replace("=", r"\=")) as err:
        write_packing(path, atoms)
    assert "extxyz header" in str(err.value)
    assert not path.exists()                 # refused before the file is opened


def test_newline_refusal_names_the_fix(tmp_path):
    atoms = _small_packing()
    atoms.info["note"] = "a\nb"
    with pytest.raises(ValueError, match="line breaks"):
        write_packing(tmp_path / "p.extxyz", atoms)


def test_info_the_header_carries_comes_back_exactly(tmp_path):
    atoms = _small_packing()
    info = {"label": 'jammed at p=1e-3, "seed" 4', "quote": "it's", "eq": "a=b", "uni": "é",
            "brace": "{x}", "p": 1e-3 / 3, "n": 7, "ok": True, "nan": float("nan"),
            "vec": np.array([0.1, 1 / 3]), "ints": [1, 2], "words": ["ab", "cd"],
            "key with space": 2.5}
    atoms.info.update(info)
    path = tmp_path / "p.extxyz"
    write_packing(path, atoms)
    for back in (ase.io.read(path), read_packing(path)):
        assert set(back.info) == set(info)
        for key, value in info.items():
            got = back.info[key]
            if isinstance(value, str):
                assert isinstance(got, str) and got == value
            else:
                np.testing.assert_array_equal(np.asarray(got), np.asarray(value))
        assert np.array_equal(back.positions, atoms.positions)
        assert np.array_equal(back.arrays["radius"], atoms.arrays["radius"])


def test_no_discs_round_trip(tmp_path):
    atoms = Atoms(cell=[2.0, 3.0, 1.0], pbc=(True, True, False))
    atoms.arrays["radius"] = np.zeros(0)
    path = tmp_path / "empty_cell.extxyz"
    write_packing(path, atoms)
    back = read_packing(path)
    assert len(back) == 0 and np.array_equal(back.cell.array, atoms.cell.array)


@pytest.mark.parametrize("content", ["", "\n", "  \n\n"])
def test_read_packing_of_an_empty_file(tmp_path, content):
    path = tmp_path / "nothing.extxyz"
    path.write_text(content)
    with pytest.raises(ValueError, match=r"nothing\.extxyz: empty file, no configuration"):
        read_packing(path)


def test_read_packing_index_out_of_range(tmp_path):
    path = tmp_path / "p.extxyz"
    write_packing(path, _small_packing())
    with pytest.raises(ValueError, match="no configuration at index 3"):
        read_packing(path, index=3)


_HEADER = ('Lattice="2.0 0.0 0.0 0.0 2.0 0.0 0.0 0.0 1.0" '
           'Properties=species:S:1:pos:R:3:radius:{kind}:{ncol} pbc="T T F"')


@pytest.mark.parametrize("kind,ncol,values", [
    ("S", 1, ["0.5", "abc"]),               # strings
    ("S", 1, ["0.5", "0.25"]),              # strings, even numeric-looking ones
    ("L", 1, ["T", "F"]),                   # booleans
    ("R", 2, ["0.5 0.5", "0.5 0.5"]),       # two values per disc
])
def test_read_packing_refuses_a_non_numeric_radius_column(tmp_path, kind, ncol, values):
    path = tmp_path / "bad.extxyz"
    rows = [f"X {0.1 + i} 0.2 0.0 {v}" for i, v in enumerate(values)]
    path.write_text("2\n" + _HEADER.format(kind=kind, ncol=ncol) + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(ValueError, match="column 'radius'"):
        read_packing(path)


def test_read_packing_makes_an_integer_radius_column_float(tmp_path):
    path = tmp_path / "int.extxyz"
    path.write_text("2\n" + _HEADER.format(kind="I", ncol=1)
                    + "\nX 0.1 0.2 0.0 1\nX 1.1 1.2 0.0 2\n")
    atoms = read_packing(path)
    assert atoms.arrays["radius"].dtype == np.float64
    np.testing.assert_array_equal(atoms.arrays["radius"], [1.0, 2.0])
    atoms.calc = GranularCalculator()
    assert np.isfinite(atoms.get_potential_energy())


@pytest.mark.parametrize("name", ["my column", "a:b", 'q"', "pos"])
def test_write_packing_refuses_a_column_name_the_header_cannot_carry(tmp_path, name):
    atoms = _small_packing()
    atoms.arrays[name] = np.arange(len(atoms), dtype=float)
    path = tmp_path / "p.extxyz"
    with pytest.raises(ValueError, match="per-disc array"):
        write_packing(path, atoms)
    assert not path.exists()


@pytest.mark.parametrize("values", [[0, 2**31], [-2**31 - 1, 5], [7, 2**40]])
@pytest.mark.parametrize("dtype", [np.int64, np.uint64])
def test_write_packing_refuses_an_integer_column_beyond_int32(tmp_path, values, dtype):
    """ASE's extxyz reader reads integer columns as int32: a larger value, in the first
    row or a later one, is refused naming the column, before the file is written."""
    if dtype is np.uint64 and min(values) < 0:
        values = [abs(v) for v in values]
    atoms = _small_packing()
    atoms.arrays["tag"] = np.zeros(len(atoms), dtype=dtype)
    atoms.arrays["tag"][[0, 3]] = values
    path = tmp_path / "p.extxyz"
    with pytest.raises(ValueError, match=r"per-disc array 'tag'.*32-bit integers"):
        write_packing(path, atoms)
    assert not path.exists()
    atoms.arrays["tag"] = np.array([2**31 - 1, 0, 1, 0, 3, 9], dtype=dtype)
    if dtype is np.int64:
        atoms.arrays["tag"][1] = -2**31
    write_packing(path, atoms)                      # the int32 range itself round-trips
    np.testing.assert_array_equal(read_packing(path).arrays["tag"], atoms.arrays["tag"])

"""The package as an ASE plugin, seen through ASE's own discovery.

Entry points (``importlib.metadata``), ASE's format registry
(``ase.io.formats.ioformats``), ``ase.io.read`` / ``ase.io.write`` by format
name, extension and content, ASE's plugin collection and ``ase info`` in a
fresh process: nothing here imports ``ase_granular.ase_plugin`` or calls the
package's readers and writers directly.  Also: jamBashBulk round trips (bit
for bit), ASE's own extxyz keeping the radii, and unsupported properties in
``calculate``.
"""
import importlib.metadata
import io
import re
import subprocess
import sys
from pathlib import Path

import ase.io
import numpy as np
import pytest
from ase.calculators.calculator import PropertyNotImplementedError
from ase.io.formats import filetype, ioformats

from ase_granular import GranularCalculator, random_packing
from reference import brute_force

DATA = Path(__file__).resolve().parent / "data" / "jambashbulk"
PACKING = DATA / "N16~P1e-3~0001.txt"
LOG = DATA / "logN16~P1e-3~0001.txt"
FORMATS = ("jambashbulk", "granular-extxyz")


def _run(code_or_args):
    """Run Python code (a str) or ``python -m ...`` args (a list) in a fresh process."""
    # ASE reports a format it failed to register with this warning: make it an error
    strict = ["-W", "error:Failed to register external IO format"]
    args = [*strict, "-c", code_or_args] if isinstance(code_or_args, str) else code_or_args
    out = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


def _same_packing(a, b):
    """Bitwise equal positions, radii, cell and pbc."""
    for name, x, y in (("positions", a.positions, b.positions),
                       ("radius", a.arrays["radius"], b.arrays["radius"]),
                       ("cell", a.cell.array, b.cell.array)):
        assert x.dtype == y.dtype == np.float64 and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name     # bit for bit, signed zeros included
    assert tuple(a.pbc) == tuple(b.pbc)


# ------------------------------------------------------------------ entry points
def test_entry_points_are_registered():
    plugins = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="ase.plugins")}
    assert plugins["granular"] == "ase_granular.ase_plugin"
    formats = {ep.name: ep.value
               for ep in importlib.metadata.entry_points(group="ase.ioformats")}
    assert formats["jambashbulk"] == "ase_granular.ase_plugin:jambashbulk"
    assert formats["granular-extxyz"] == "ase_granular.ase_plugin:granular_extxyz"


def test_loading_the_plugin_costs_ase_users_no_numba_or_matscipy():
    """ASE imports the plugin module on every ``import ase.io``: the package's namespaces
    load on first use only (its ``__init__``), so that import stays light."""
    loaded = _run("import sys, ase.io, ase_granular.ase_plugin; "
                  "print(sorted(m for m in ('numba', 'matscipy', 'ase_granular.io', "
                  "'ase_granular.calculator') if m in sys.modules))")
    assert loaded.strip() == "[]"
    used = _run("import sys, ase_granular; ase_granular.GranularCalculator; "
                "print(all(m in sys.modules for m in ('numba', 'ase_granular.calculator')))")
    assert used.strip() == "True"
    # every module of the package is an attribute on first access, as when it was eager
    reached = _run("import ase_granular as g; print(g.calculator.GranularCalculator is "
                   "g.GranularCalculator, g.linalg.Factor.__name__, g.progress.__name__)")
    assert reached.split() == ["True", "Factor", "ase_granular.progress"]
    missing = _run("import ase_granular as g\ntry:\n    g.no_such_thing\n"
                   "except AttributeError as e:\n    print(e)")
    assert "has no attribute 'no_such_thing'" in missing


def test_ase_io_formats_registry():
    jbb = ioformats["jambashbulk"]
    # one packing a file, read as bytes (comments may hold any bytes)
    assert (jbb.code, jbb.module_name, jbb.extensions) == ("1B", "ase_granular.jambashbulk",
                                                          ["jbb"])
    assert jbb.can_read and jbb.can_write
    gx = ioformats["granular-extxyz"]
    # several frames a file (the optimisers' extxyz trajectories)
    assert (gx.code, gx.module_name, gx.extensions) == ("+F", "ase_granular.io", [])
    assert gx.can_read and gx.can_write
    # ASE's own extension table is untouched: .jbb is ours, .xyz stays ASE's extxyz
    from ase.io.formats import extension2format
    assert extension2format["jbb"] is jbb and extension2format["xyz"].name == "extxyz"


@pytest.mark.parametrize("first", ["import ase.io", "import ase_granular",
                                   "import ase._4.plugins"])
def test_registration_in_any_import_order(first):
    """ASE loads the ``ase.ioformats`` entry points while ``ase.io.formats`` is
    half imported: the package must import then, without a warning (ASE turns
    a failed registration into a warning, an error here)."""
    out = _run(f"""{first}
import ase.io
from ase.io.formats import ioformats
from ase._4.plugins import plugins
print(sorted(n for n in ioformats if n in {FORMATS!r}))
print(sorted(p.name for p in plugins.calculators))
print(sorted(p.name for p in plugins.io_formats if p.package == 'ase_granular'))
""")
    lines = out.splitlines()
    assert lines[0] == str(sorted(FORMATS))
    assert "granular" in lines[1]
    assert lines[2] == str(sorted(FORMATS))


def test_ase_plugin_collection():
    from ase._4.plugins import plugins
    calculators = {p.name: p for p in plugins.calculators}
    plugin = calculators["granular"]
    assert plugin.implementation is GranularCalculator
    assert plugin.package == "ase_granular" and plugin.version == "0.1.0"
    assert "O'Hern" in plugin.citation
    io_plugins = {p.name: p for p in plugins.io_formats if p.package == "ase_granular"}
    assert set(io_plugins) == set(FORMATS)
    jbb = io_plugins["jambashbulk"]
    assert jbb.can_read and jbb.can_write and jbb.extensions == ["jbb"]
    atoms = jbb.read(str(PACKING))          # ASE's newer plugin interface reads it too
    assert len(atoms) == 16 and atoms.arrays["radius"].max() == 1.4


def test_ase_info_lists_the_plugin():
    out = _run(["-m", "ase", "info", "--plugins"])
    section = out[out.index("ase_granular 0.1.0"):]
    lines = [line.strip() for line in section.splitlines()]
    assert lines[lines.index("CalculatorPlugin") + 2] == "granular"
    assert set(lines[lines.index("IOFormatPlugin") + 2].split(", ")) == set(FORMATS)
    formats = _run(["-m", "ase", "info", "--formats"])
    assert "  jambashbulk [rw/single/binary, ext=jbb]: jamBashBulk packing" in formats
    assert "  granular-extxyz [rw/multi]: Extended XYZ" in formats
    files = _run(["-m", "ase", "info", "--files", str(PACKING), str(LOG)])
    packing_line, log_line = files.splitlines()
    assert packing_line.endswith("(jambashbulk)") and "jambashbulk)" not in log_line


# ------------------------------------------------------------------ jamBashBulk
def test_jambashbulk_by_name_content_and_extension(tmp_path):
    by_name = ase.io.read(PACKING, format="jambashbulk")
    assert filetype(str(PACKING)) == "jambashbulk"        # a .txt file, by its header line
    assert filetype(str(LOG)) != "jambashbulk"
    _same_packing(ase.io.read(PACKING), by_name)
    path = tmp_path / "copy.jbb"
    ase.io.write(path, by_name)                            # by extension
    assert path.read_text().splitlines()[1].startswith("N = 16 ,L = ")
    _same_packing(ase.io.read(path), by_name)
    _same_packing(ase.io.read(path, format="jambashbulk"), by_name)
    # file objects, as ASE passes them
    buffer = io.StringIO()
    ase.io.write(buffer, by_name, format="jambashbulk")
    _same_packing(ase.io.read(io.StringIO(buffer.getvalue()), format="jambashbulk"), by_name)


def test_jambashbulk_reads_the_fixture_as_printed():
    """Cell from the L1, L2 rows, radii to arrays['radius'], each long double to
    its nearest double; reproduces the log's energy, stress and contacts
    (tolerances of test_jambashbulk.py)."""
    atoms = ase.io.read(PACKING)
    text = PACKING.read_text().splitlines()
    rows = [[float(v) for v in line.split(",") if v.strip()] for line in text[6:22]]
    assert text[5] == "{" and text[22] == "}"
    np.testing.assert_array_equal(atoms.positions[:, :2], np.array(rows)[:, :2])
    np.testing.assert_array_equal(atoms.arrays["radius"], np.array(rows)[:, 2])
    np.testing.assert_array_equal(atoms.cell.array, [
        [float("9.5393607291793076335"), 0.0, 0.0],
        [float("0.0630575654921525210"), float("9.5693366275464142399"), 0.0],
        [0.0, 0.0, 1.0]])
    assert tuple(atoms.pbc) == (True, True, False)
    log = [float(v) for v in LOG.read_text().split()[:21]]
    U, sxx, syy, sxy, Z = log[13], log[10], log[11], log[12], log[8]
    atoms.calc = GranularCalculator(k=1.0, alpha=2.0)
    assert atoms.get_potential_energy() == pytest.approx(U, rel=1e-12)
    s = atoms.get_stress()
    np.testing.assert_allclose(s[[0, 1, 5]], [sxx, syy, sxy], rtol=0, atol=1e-15)
    ref = brute_force(atoms.positions, atoms.cell.array, atoms.arrays["radius"])
    assert 2 * ref["contacts"] / len(atoms) == Z == 4.125


def _packings():
    rng = np.random.default_rng(7)
    out = [random_packing(40, 0.85, tilt=0.3, lz=2.5, seed=1),
           random_packing(9, 0.9, ratio=1.0 / 3.0, radius=1e-7, seed=2),   # tiny lengths
           random_packing(30, 0.8, tilt=-2.7, radius=3e9, lz=7e-3, seed=3)]
    unwrapped = random_packing(25, 0.88, tilt=0.1, seed=4)
    unwrapped.positions[:, :2] += rng.normal(0, 50, (25, 2))    # negative, far outside
    unwrapped.positions[0, :2] = [-0.0, 5e-324]                   # signed zero, subnormal
    unwrapped.arrays["radius"] = rng.uniform(0.4, 0.8, 25)        # arbitrary doubles
    out.append(unwrapped)
    out.append(ase.io.read(PACKING))
    return out


@pytest.mark.parametrize("index", range(5))
def test_jambashbulk_round_trip_is_exact(tmp_path, index):
    atoms = _packings()[index]
    path = tmp_path / "p.jbb"
    ase.io.write(path, atoms)
    back = ase.io.read(path)
    _same_packing(back, atoms)
    # jamBashBulk's own reader takes fixed point only: no exponent in any number
    header_and_discs = path.read_text().split("\n", 1)[1]
    assert not re.search(r"[\d.][eE]|[eE][-+]?\d", header_and_discs)
    # and a second write is the same text
    ase.io.write(tmp_path / "q.jbb", back)
    assert (tmp_path / "q.jbb").read_text() == path.read_text()


def test_jambashbulk_header_labels(tmp_path):
    atoms = random_packing(8, 0.9, seed=5)
    ase.io.write(tmp_path / "a.jbb", atoms)
    assert "P =" not in (tmp_path / "a.jbb").read_text()        # unknown: left out
    assert "pressure" not in ase.io.read(tmp_path / "a.jbb").info
    ase.io.write(tmp_path / "b.jbb", atoms, pressure=2e-3, target_pressure=1e-3)
    text = (tmp_path / "b.jbb").read_text()
    assert ",P = 0.002 ,P0= 0.001 ," in text
    info = ase.io.read(tmp_path / "b.jbb").info
    assert (info["pressure"], info["target_pressure"]) == (2e-3, 1e-3)


@pytest.mark.parametrize("change, match", [
    (lambda a: a.arrays.pop("radius"), "no radii"),
    (lambda a: a.set_cell(a.cell.array + [[0, 1e-3, 0], [0, 0, 0], [0, 0, 0]]), r"cell\[0, 1\]"),
    (lambda a: a.set_cell(a.cell.array + [[0, 0, 0], [0, 0, 0], [1e-21, 0, 0]]), r"cell\[2, 0\]"),
    (lambda a: a.set_cell(a.cell.array * [[-1], [1], [1]]), "L1x"),
    (lambda a: a.set_pbc(True), "pbc"),
    (lambda a: a.positions.__setitem__((0, 0), np.nan), "positions hold NaN"),
    (lambda a: a.arrays.__setitem__("radius", np.ones((len(a), 2))), "one number per disc"),
])
def test_jambashbulk_writer_refuses_what_the_format_cannot_hold(tmp_path, change, match):
    atoms = random_packing(8, 0.9, tilt=0.2, seed=6)
    change(atoms)
    path = tmp_path / "bad.jbb"
    with pytest.raises(ValueError, match=match):
        ase.io.write(path, atoms)
    assert not path.exists() or path.read_text() == ""


@pytest.mark.parametrize("text, match", [
    ("# only a comment\n", "no jamBashBulk header"),
    ("N = 2 ,L = 3.0 ,L1= { 3.0 , 0.0 } ,P = 0.1 ,\n{\n0 , 0 , 1 ,\n1 , 1 , 1 ,\n}\n", "no L2"),
    ("N = 2 ,L1= { 3.0 , 0.0 } ,L2= { 0.0 , 3.0 } ,\n{\n0 , 0 , 1 ,\n}\n", "hold 6 numbers"),
    ("N = 1 ,L1= { 3.0 , 0.0 } ,L2= { 0.0 , 3.0 } ,\n{\n0 , x , 1 ,\n}\n", "'x' is not a number"),
    ("N = 1 ,L1= { 3.0 , 0.0 } ,L2= { 0.0 , 3.0 } ,\n{\n0 , 0 , 1 ,\n}\nN = 1\n", "one packing"),
    ("N = 1 ,L1= { 3.0 } ,L2= { 0.0 , 3.0 } ,\n{\n0 , 0 , 1 ,\n}\n", "2D vector"),
])
def test_jambashbulk_reader_names_the_problem(tmp_path, text, match):
    path = tmp_path / "bad.jbb"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        ase.io.read(path, format="jambashbulk")


#: what may come before the header line: a UTF-8 byte-order mark, comment lines of
#: any bytes (an author's name in Latin-1, in cp1252, in UTF-8; bytes of no encoding)
PREFIXES = [b"\xef\xbb\xbf", b"\xef\xbb\xbf# by Jos\xc3\xa9\n",
            b"# author: Jos\xe9 M\xfcller\n", b"\xef\xbb\xbf#\x93quoted\x94\n# \xff\xfe\x00\n",
            b"  # \xe9\n\n#\xc3\n"]


@pytest.mark.parametrize("prefix", PREFIXES)
@pytest.mark.parametrize("suffix", [".jbb", ".txt"])
@pytest.mark.parametrize("newline", [b"\n", b"\r\n"])
def test_jambashbulk_reads_a_byte_order_mark_and_any_bytes_in_comments(tmp_path, prefix,
                                                                       suffix, newline):
    """By extension or by content (ASE's ``filetype``), by path or from a binary
    file object: the packing as without the prefix."""
    want = ase.io.read(PACKING)
    path = tmp_path / f"packing{suffix}"
    path.write_bytes((prefix + PACKING.read_bytes()).replace(b"\n", newline))
    assert filetype(str(path)) == "jambashbulk"
    _same_packing(ase.io.read(path), want)
    with open(path, "rb") as fd:
        _same_packing(ase.io.read(fd, format="jambashbulk"), want)
    lz = random_packing(5, 0.8, lz=2.5, seed=11)         # the writer's Lz comment still read
    ase.io.write(tmp_path / "lz.jbb", lz)
    (tmp_path / "lz.jbb").write_bytes(prefix + (tmp_path / "lz.jbb").read_bytes())
    _same_packing(ase.io.read(tmp_path / "lz.jbb"), lz)


@pytest.mark.parametrize("where, old, new, match", [
    ("a disc line", b"{\n", b"{\n\xe9", r"line 7 holds the byte b'\\xe9' \(column 1\)"),
    ("the header", b" ,P = ", b" ,\xff= ", r"line 5 holds the byte b'\\xff' \(column 1\d\d\)"),
    ("a number", b"{\n", b"{\n\xd9\xa3", r"= '\u0663[0-9.]+' is not a number"),   # Arabic-Indic 3
    ("N", b"N = 16 ,", b"N = 1\xd9\xa6 ,", r"N = '1\u0666' is not a number of discs"),
    ("N", b"N = 16 ,", b"N = 1_6 ,", r"N = '1_6' is not a number of discs"),
])
def test_jambashbulk_reader_names_the_file_for_bytes_it_cannot_read(tmp_path, where, old,
                                                                     new, match):
    """Outside comments numbers are strict: ASCII digits, and bytes that are not
    UTF-8 give a ValueError naming the file, the line and the byte."""
    path = tmp_path / "bad.jbb"
    path.write_bytes(PACKING.read_bytes().replace(old, new, 1))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*" + match):
        ase.io.read(path)


def test_jambashbulk_from_a_text_file_object(tmp_path):
    """A text file object (StringIO, or a file opened in text mode): read as its
    characters; one whose encoding fails gives a ValueError naming the file."""
    want = ase.io.read(PACKING)
    text = "\ufeff# Jos\u00e9\n" + PACKING.read_text()
    _same_packing(ase.io.read(io.StringIO(text), format="jambashbulk"), want)
    path = tmp_path / "latin.jbb"
    path.write_bytes(b"# Jos\xe9\n" + PACKING.read_bytes())
    _same_packing(ase.io.read(path), want)
    with open(path, encoding="utf-8") as fd:
        with pytest.raises(ValueError, match=re.escape(str(path)) + r": the file is not text"
                                             r".*opened in binary mode"):
            ase.io.read(fd, format="jambashbulk")


# ------------------------------------------------------------------ extxyz
def test_ase_extxyz_keeps_the_radii(tmp_path):
    """ASE's own writer (8 decimals per column) of a package packing with its
    calculator attached: the radii come back, and a new calculator works on
    the frame read back (against the brute-force reference)."""
    atoms = random_packing(64, 0.9, tilt=0.1, seed=8)
    atoms.calc = GranularCalculator()
    energy, stress = atoms.get_potential_energy(), atoms.get_stress()
    path = tmp_path / "x.extxyz"
    ase.io.write(path, atoms)
    back = ase.io.read(path)
    np.testing.assert_array_equal(back.arrays["radius"], atoms.arrays["radius"])  # 0.5, 0.7
    np.testing.assert_array_equal(back.cell.array, atoms.cell.array)
    assert np.abs(back.positions - atoms.positions).max() <= 5e-9     # printed with %16.8f
    assert back.get_potential_energy() == energy                      # ASE's stored result
    back.calc = GranularCalculator()
    ref = brute_force(back.positions, back.cell.array, back.arrays["radius"])
    assert back.get_potential_energy() == pytest.approx(ref["energy"], rel=1e-12)
    np.testing.assert_allclose(back.get_stress(), ref["stress"], rtol=0,
                               atol=1e-12 * np.abs(ref["stress"]).max())
    assert back.get_potential_energy() == pytest.approx(energy, rel=1e-6)
    np.testing.assert_allclose(back.get_stress(), stress, rtol=0, atol=1e-6 * abs(stress).max())


def test_granular_extxyz_is_exact_and_plain_extxyz(tmp_path):
    atoms = _packings()[3]                      # arbitrary radii, unwrapped positions
    atoms.calc = GranularCalculator()
    path = tmp_path / "x.extxyz"
    ase.io.write(path, atoms, format="granular-extxyz")
    for back in (ase.io.read(path, format="granular-extxyz"), ase.io.read(path)):
        _same_packing(back, atoms)
        back.calc = GranularCalculator()
        assert back.get_potential_energy() == atoms.get_potential_energy()
        np.testing.assert_array_equal(back.get_stress(), atoms.get_stress())


#: indices as ase.io.read takes them: ints, negative ints, slices and their strings
INDICES = [0, 1, 2, -1, -2, -4, 5, -9, ":", "1:3", "::2", "1::2", "-3:", "::-1", "5:",
           slice(None), slice(1, None, 2), slice(-2, None), slice(3, 0, -1), slice(0, 0)]


def _frames(count):
    frames = [random_packing(3 + i, 0.6, tilt=0.3 * i - 0.4, seed=20 + i) for i in range(count)]
    for i, atoms in enumerate(frames):
        atoms.info["frame"] = i
        atoms.arrays["radius"] *= 1.0 + 1e-9 * np.arange(len(atoms))   # all digits matter
    return frames


def _selection(read, path, index, fmt):
    """What ``read(path, index, format=fmt)`` gives: frame numbers, or the exception's type."""
    try:
        images = read(path, index, format=fmt)
    except Exception as err:
        return type(err)
    if isinstance(images, ase.Atoms):
        return images.info["frame"]
    return [atoms.info["frame"] for atoms in images]


@pytest.mark.parametrize("count", [1, 2, 4, 7])
def test_granular_extxyz_selects_frames_as_ase_extxyz(tmp_path, count):
    """A file of several frames (appended, as the optimisers' extxyz trajectories
    are written): ``ase.io.read`` and ``ase.io.iread`` select by ``index``
    exactly as ASE's own extxyz, every frame exact."""
    frames = _frames(count)
    path = tmp_path / "frames.extxyz"
    for atoms in frames:
        ase.io.write(path, atoms, format="granular-extxyz", append=True)
    for index in INDICES:
        want = _selection(ase.io.read, path, index, "extxyz")
        assert _selection(ase.io.read, path, index, "granular-extxyz") == want, index
        iread = lambda *a, **k: list(ase.io.iread(*a, **k))     # noqa: E731
        assert _selection(iread, path, index, "granular-extxyz") == \
            _selection(iread, path, index, "extxyz"), index
    assert [a.info["frame"] for a in ase.io.iread(path, format="granular-extxyz")] == \
        list(range(count))
    for atoms, back in zip(frames, ase.io.read(path, ":", format="granular-extxyz")):
        _same_packing(back, atoms)
    _same_packing(ase.io.read(path, 0, format="granular-extxyz"), frames[0])


def test_granular_extxyz_writes_a_list_and_checks_every_frame_first(tmp_path):
    frames = _frames(3)
    appended, path = tmp_path / "appended.extxyz", tmp_path / "frames.extxyz"
    for atoms in frames:
        ase.io.write(appended, atoms, format="granular-extxyz", append=True)
    ase.io.write(path, frames, format="granular-extxyz")
    assert path.read_text() == appended.read_text()
    assert [a.info["frame"] for a in ase.io.read(path, ":", format="granular-extxyz")] == \
        [0, 1, 2]
    frames[2].info["note"] = "two\nlines"
    bad = tmp_path / "bad.extxyz"
    with pytest.raises(ValueError, match=r"atoms.info\['note'\]"):
        ase.io.write(bad, frames, format="granular-extxyz")
    assert not bad.exists() or bad.read_text() == ""        # no frame written


@pytest.mark.parametrize("index", [0, -1, ":", "0:", "-1:", slice(None), 1, -2, "1:", "2::"])
def test_jambashbulk_is_one_packing_a_file_as_ase_single_image_formats(tmp_path, index):
    """0, -1 and ':' give the packing; an index past it fails as for ASE's own
    one-image formats (vasp's POSCAR here)."""
    atoms = _packings()[0]
    path = tmp_path / "p.jbb"
    ase.io.write(path, atoms)
    ase.io.write(tmp_path / "POSCAR", atoms, format="vasp")
    try:
        expected = ase.io.read(tmp_path / "POSCAR", index, format="vasp")
    except Exception as err:
        with pytest.raises(type(err)):
            ase.io.read(path, index)
        with pytest.raises(type(err)):
            next(ase.io.iread(path, index))
        return
    back = ase.io.read(path, index)
    assert isinstance(back, list) == isinstance(expected, list)
    for frame in back if isinstance(back, list) else [back]:
        _same_packing(frame, atoms)
    with pytest.raises(ValueError, match="can only store 1 Atoms"):
        ase.io.write(tmp_path / "two.jbb", [atoms, atoms])


# ------------------------------------------------------------------ properties
def test_calculate_refuses_unsupported_properties():
    atoms = random_packing(16, 0.9, seed=9)
    calc = atoms.calc = GranularCalculator()
    with pytest.raises(PropertyNotImplementedError, match="magmom property not implemented"):
        calc.get_property("magmom", atoms)
    for properties in (["magmom"], ["energy", "magmom"], ("forces", "dipole")):
        with pytest.raises(PropertyNotImplementedError, match="property not implemented"):
            calc.calculate(atoms, properties)
        assert calc.results == {}            # nothing computed, nothing cached
    with pytest.raises(TypeError, match="list of names"):
        calc.calculate(atoms, "energy")
    calc.calculate(atoms, ["energy", "forces"])
    ref = brute_force(atoms.positions, atoms.cell.array, atoms.arrays["radius"])
    assert calc.results["energy"] == pytest.approx(ref["energy"], rel=1e-12)
    assert set(calc.results) >= {"energy", "free_energy", "forces"}


def test_get_forces_does_not_go_through_calculate(monkeypatch):
    """The check costs get_forces nothing: ASE's getters reach the calculator's
    own get_property, never calculate."""
    atoms = random_packing(32, 0.9, seed=10)
    atoms.calc = GranularCalculator()

    def calculate(*args, **kwargs):
        raise AssertionError("calculate called")

    monkeypatch.setattr(atoms.calc, "calculate", calculate)
    for _ in range(2):
        atoms.positions[0, 0] += 1e-3
        atoms.get_forces(), atoms.get_stress(), atoms.get_potential_energy()


def test_the_top_level_lists_only_public_names():
    """``dir(ase_granular)``: the top-level names, the namespaces and ``__version__``;
    not what the module imports for itself (``importlib`` was listed)."""
    import ase_granular
    names = dir(ase_granular)
    assert set(ase_granular.__all__) <= set(names)
    assert "importlib" not in names
    assert all(not n.startswith("_") or n in ("__all__", "__version__") for n in names), names
    for name in names:
        getattr(ase_granular, name)          # each one resolves

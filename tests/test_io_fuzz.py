"""A property-based fuzzer of the package's file formats, several frames a file.

``granular-extxyz`` (several frames a file): N random frames (any cell, tilts
and out-of-plane parts included, any finite doubles, signed zeros and
subnormals, radii, pbc, per-disc float and 32-bit integer columns, ``info``
numbers, a calculator attached) written by ``ase.io.write`` (a list, or one frame at a time with
``append=True``), then read back by ``ase.io.read`` with random ints and
slices (and their strings) and by ``ase.io.iread``.  Invariant: the frames
selected are those ASE's own ``extxyz`` reader selects from the same file
(mostly Python's ``frames[index]``, but not always, and not the same in every
ASE version: with a slice's stop >= 0 and a negative start or step ASE counts
from the stop, and ASE releases differ on an empty frame's index -2; so the
fuzzer holds the package to ASE, not to Python), each bit for bit the frame
written, without the calculator (its results are not stored), the user's
frames unchanged; :func:`~ase_granular.io.read_packing` and
:func:`~ase_granular.io.read_trajectory` select the same frames.

``jambashbulk`` (one packing a file): random packings on its lattice, a UTF-8
byte-order mark and ``#`` comment lines of random bytes before the header,
``.jbb`` or ``.txt`` (found by content); read back by path and from a binary
file by random indices.  Invariant: an index ASE's own one-image formats
(vasp) accept gives the packing (x, y, radii, cell, ``Lz``, ``P``), bit for
bit; one they refuse is refused the same way; a list of more than one frame
is refused by ``ase.io.write``.

Examples are fixed (``derandomize=True``) and few enough for the suite (a
few hundred, seconds).  By hand, for thousands:
``ASE_GRANULAR_FUZZ_SCALE=20 python -m pytest -q tests/test_io_fuzz.py``
(twenty times the suite's examples, as for every fuzzer here).
"""
import io
from pathlib import Path

import ase.io
import numpy as np
from ase import Atoms
from ase.calculators.singlepoint import SinglePointCalculator
from helpers import FUZZ_SCALE
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ase_granular.io import read_packing, read_trajectory

def fuzz(examples):
    return settings(max_examples=FUZZ_SCALE * examples, derandomize=True, deadline=None,
                    database=None, print_blob=False,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


FINITE = st.floats(allow_nan=False, allow_infinity=False)
POSITIVE = st.floats(min_value=0.0, exclude_min=True, allow_infinity=False)
SMALL_INT = st.integers(-9, 9)


def _slice_text(s):
    return ":".join("" if v is None else str(v) for v in (s.start, s.stop, s.step))


SLICES = st.builds(slice, st.none() | SMALL_INT, st.none() | SMALL_INT,
                   st.none() | st.integers(-4, 4).filter(bool))
#: what ase.io.read takes as index: ints, slices, their strings, ":"
INDICES = st.one_of(SMALL_INT, SLICES, SLICES.map(_slice_text), st.just(":"),
                    SMALL_INT.map(str))


def _exactly(a, b):
    """Same dtype, shape and bytes (signed zeros included)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# ------------------------------------------------------------------ granular-extxyz
@st.composite
def extxyz_frame(draw, number):
    n = draw(st.integers(0, 5))
    atoms = Atoms(symbols=["X"] * n,
                  positions=draw(st.lists(st.tuples(FINITE, FINITE, FINITE),
                                          min_size=n, max_size=n)) or np.zeros((0, 3)),
                  cell=np.array(draw(st.lists(FINITE, min_size=9, max_size=9))).reshape(3, 3),
                  pbc=draw(st.tuples(st.booleans(), st.booleans(), st.booleans())))
    atoms.arrays["radius"] = np.array(draw(st.lists(POSITIVE, min_size=n, max_size=n)),
                                      dtype=float)
    if draw(st.booleans()):
        atoms.arrays["v"] = np.array(draw(st.lists(FINITE, min_size=2 * n, max_size=2 * n)),
                                     dtype=float).reshape(n, 2)
    if draw(st.booleans()):
        atoms.arrays["tag_"] = np.array(draw(st.lists(st.integers(-2**31, 2**31 - 1),
                                                      min_size=n, max_size=n)), dtype=np.int64)
    atoms.info["frame"] = number
    atoms.info["x"] = draw(FINITE)
    if draw(st.booleans()):
        atoms.calc = SinglePointCalculator(
            atoms, energy=draw(FINITE),
            forces=np.array(draw(st.lists(FINITE, min_size=3 * n, max_size=3 * n))
                            ).reshape(n, 3),
            stress=np.array(draw(st.lists(FINITE, min_size=6, max_size=6))))
    return atoms


@st.composite
def extxyz_frames(draw):
    count = draw(st.integers(1, 6))
    return [draw(extxyz_frame(i)) for i in range(count)]


def _snapshot(atoms):
    calc = None if atoms.calc is None else {k: np.copy(v) for k, v in atoms.calc.results.items()}
    return ({k: v.copy() for k, v in atoms.arrays.items()}, atoms.cell.array.copy(),
            tuple(atoms.pbc), dict(atoms.info), calc)


def _same_snapshot(a, b):
    (arrays_a, cell_a, pbc_a, info_a, calc_a), (arrays_b, cell_b, pbc_b, info_b, calc_b) = a, b
    return (set(arrays_a) == set(arrays_b) and all(_exactly(arrays_a[k], arrays_b[k])
                                                   for k in arrays_a)
            and _exactly(cell_a, cell_b) and pbc_a == pbc_b and info_a == info_b
            and (calc_a is None) == (calc_b is None)
            and (calc_a is None or (set(calc_a) == set(calc_b) and
                                    all(_exactly(calc_a[k], calc_b[k]) for k in calc_a))))


def _check_frame(back, written):
    """``back`` (read) is ``written`` bit for bit, without a calculator."""
    assert back.calc is None
    assert set(back.arrays) == set(written.arrays)
    for name, values in written.arrays.items():
        if values.dtype.kind in "iu":          # ASE's reader gives int32
            assert back.arrays[name].dtype.kind == "i", name
            assert np.array_equal(back.arrays[name], values), name
        else:
            assert _exactly(back.arrays[name], values), name
    assert _exactly(back.cell.array, written.cell.array)
    assert tuple(back.pbc) == tuple(written.pbc)
    assert set(back.info) == set(written.info)
    assert back.info["frame"] == written.info["frame"]
    assert _exactly(float(back.info["x"]), written.info["x"])


def _selected(read, path, index, fmt):
    """Frame numbers ``read`` gives, or the type of the exception it raises."""
    try:
        images = read(path, index, format=fmt)
    except Exception as err:
        return type(err), None
    single = isinstance(images, Atoms)
    images = [images] if single else list(images)
    return ("one" if single else "list", [int(a.info["frame"]) for a in images]), images


def _iread(path, index, format):
    return list(ase.io.iread(path, index, format=format))


@fuzz(150)
@given(frames=extxyz_frames(), indices=st.lists(INDICES, min_size=1, max_size=6),
       appended=st.booleans())
def test_granular_extxyz_frames_come_back_as_ase_extxyz_selects_them(tmp_path_factory, frames,
                                                                     indices, appended):
    path = Path(tmp_path_factory.mktemp("fuzz")) / "frames.extxyz"
    before = [_snapshot(atoms) for atoms in frames]
    if appended:
        for atoms in frames:
            ase.io.write(path, atoms, format="granular-extxyz", append=True)
    else:
        ase.io.write(path, frames, format="granular-extxyz")
    assert all(_same_snapshot(_snapshot(a), b) for a, b in zip(frames, before))
    for back in ase.io.iread(path, format="granular-extxyz"):
        _check_frame(back, frames[back.info["frame"]])
    assert len(ase.io.read(path, ":", format="granular-extxyz")) == len(frames)
    for index in indices:
        for read in (ase.io.read, _iread):
            want, _ = _selected(read, path, index, "extxyz")
            got, images = _selected(read, path, index, "granular-extxyz")
            assert got == want, (index, read)
            for back in images or []:
                _check_frame(back, frames[back.info["frame"]])
        # the package's own readers select as ASE does
        want, _ = _selected(ase.io.read, path, index, "extxyz")
        got, images = _selected(lambda p, i, format: read_trajectory(p, i), path, index, None)
        assert got == want, index
        if isinstance(index, int):
            try:
                atoms = read_packing(path, index)
            except ValueError as err:
                assert want is StopIteration and "no configuration at index" in str(err)
            else:
                assert want == ("one", [atoms.info["frame"]])
                _check_frame(atoms, frames[atoms.info["frame"]])


# ------------------------------------------------------------------ jambashbulk
@st.composite
def jambashbulk_packing(draw):
    n = draw(st.integers(0, 5))
    lz = draw(FINITE.filter(bool))
    cell = [[draw(POSITIVE), 0.0, 0.0], [draw(FINITE), draw(POSITIVE), 0.0], [0.0, 0.0, lz]]
    xy = np.array(draw(st.lists(st.tuples(FINITE, FINITE), min_size=n, max_size=n)),
                  dtype=float).reshape(n, 2)
    atoms = Atoms(symbols=["X"] * n, positions=np.column_stack([xy, np.full(n, lz / 2)]),
                  cell=cell, pbc=(True, True, False))
    atoms.arrays["radius"] = np.array(draw(st.lists(POSITIVE, min_size=n, max_size=n)),
                                      dtype=float)
    if draw(st.booleans()):
        atoms.info["pressure"] = draw(FINITE)
    return atoms


#: a comment line of any bytes but line breaks
COMMENT = st.binary(max_size=30).map(lambda b: b"#" + b.replace(b"\n", b"").replace(b"\r", b""))
PREFIX = st.tuples(st.sampled_from([b"", b"\xef\xbb\xbf"]), st.lists(COMMENT, max_size=3),
                   st.sampled_from([b"\n", b"\r\n"])).map(
    lambda t: t[0] + b"".join(line + t[2] for line in t[1]))


def _vasp_selection(index, atoms):
    """What ASE's one-image vasp format gives for ``index``: 'one', 'list' or the
    exception's type."""
    text = io.StringIO()
    ase.io.write(text, Atoms("H", cell=[1, 1, 1], pbc=True), format="vasp")
    try:
        images = ase.io.read(io.StringIO(text.getvalue()), index, format="vasp")
    except Exception as err:
        return type(err)
    return "one" if isinstance(images, Atoms) else ("list", len(images))


@fuzz(150)
@given(frames=st.lists(jambashbulk_packing(), min_size=1, max_size=3), prefix=PREFIX,
       suffix=st.sampled_from([".jbb", ".txt"]),
       indices=st.lists(INDICES, min_size=1, max_size=4))
def test_jambashbulk_is_one_packing_a_file_read_exactly(tmp_path_factory, frames, prefix,
                                                        suffix, indices):
    path = Path(tmp_path_factory.mktemp("fuzz")) / f"packing{suffix}"
    if len(frames) > 1:
        try:
            ase.io.write(path, frames, format="jambashbulk")
        except ValueError as err:
            assert "can only store 1 Atoms" in str(err)
        else:
            raise AssertionError("a list of packings written to one jamBashBulk file")
    atoms = frames[0]
    ase.io.write(path, atoms, format="jambashbulk")
    path.write_bytes(prefix + path.read_bytes())
    for index in indices:
        want = _vasp_selection(index, atoms)
        for source in ("path", "binary file"):
            fd = open(path, "rb") if source == "binary file" else path
            try:
                back = ase.io.read(fd, index, format=None if fd is path else "jambashbulk")
            except Exception as err:
                assert type(err) is want, (index, source, err)
                continue
            finally:
                if fd is not path:
                    fd.close()
            got = "one" if isinstance(back, Atoms) else ("list", len(back))
            assert got == want, (index, source)
            for frame in [back] if isinstance(back, Atoms) else back:
                assert _exactly(frame.positions[:, :2], atoms.positions[:, :2])
                assert _exactly(frame.positions[:, 2], np.full(len(atoms), atoms.cell[2, 2] / 2))
                assert _exactly(frame.arrays["radius"], atoms.arrays["radius"])
                assert _exactly(frame.cell.array, atoms.cell.array)
                assert tuple(frame.pbc) == (True, True, False)
                assert frame.info.get("pressure") == atoms.info.get("pressure")

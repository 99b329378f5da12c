"""Files: packings (extxyz, jamBashBulk) and records (CSV / JSON lines) (layer: IO).

Packings are written as extended XYZ that ``ase.io.read`` reads back, with
every float printed by ``repr`` (shortest exact round trip), so positions,
radii, cell and ``atoms.info`` scalars come back bit for bit.  (ASE's own
extxyz writer prints per-atom columns with 8 decimals.)

The extxyz comment line is one line of ``key=value`` items that ASE parses
back with its own rules: a backslash escapes the next character, whitespace
separates items, quotes and brackets delimit, text that looks like a number
or ``T``/``F`` comes back as a number or a boolean, and some keys (``energy``,
``stress``, ``Lattice`` ...) are taken by the reader.  So not every
``atoms.info`` item survives: a string with a line break ends the header and
leaves a file that cannot be read at all, a backslash is dropped, a tab splits
the item in two, ``None`` comes back as ``True``, an empty string swallows the
next item.  :func:`write_packing` therefore parses the header it is about to
write with ASE's reader and refuses (``ValueError`` naming the key) any item
that would not come back equal, before it opens the file.

jamBashBulk packings (:func:`read_jambashbulk`, :func:`write_jambashbulk`,
which live in :mod:`ase_granular.jambashbulk`; this module gives them on first
access) are the text files of the jamBashBulk code (Van Hecke group, Leiden):
a header with the lattice vectors, then ``x, y, R`` per disc.  Both formats are
registered with ASE (:mod:`~ase_granular.ase_plugin`): ``ase.io.read`` and
``ase.io.write`` take them by the names ``'jambashbulk'`` (extension
``.jbb``, and jamBashBulk's own ``.txt`` files by their content) and
``'granular-extxyz'`` (this module's exact extxyz; by name only, its files
are plain extxyz that ASE's own reader reads).
"""
import contextlib
import csv
import io
import json
import math
import re
import warnings
from collections.abc import Mapping
from pathlib import Path

import ase.io
import numpy as np
from ase import Atoms

#: per-disc array names written to the Properties header (which ':' and white space split)
_COLUMN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


# ------------------------------------------------------------------ trajectories
#: where a ``.traj`` frame keeps the radii (ASE's trajectory format stores
#: ``atoms.info`` but not custom per-atom arrays)
TRAJECTORY_RADIUS_KEY = "radius"


class RadiiTrajectory:
    """Optimiser mixin: ``trajectory=`` frames keep ``arrays['radius']``.

    Put it first among the bases of an ``ase.optimize.Optimizer`` subclass
    (:class:`ase_granular.optimize.FIRE` and :class:`ase_granular.optimize.newton.Newton`
    have it).  A trajectory named ``*.extxyz`` or ``*.xyz`` gets one exact
    extxyz frame a step (:func:`write_packing`, appended), which
    ``ase.io.read`` reads with its radii; any other name (ASE's ``.traj``) is
    ASE's own trajectory, with the radii in ``info['radius']`` of each frame
    (set only while the frame is written: the atoms are not changed), which
    :func:`read_trajectory` moves back to ``arrays['radius']``.
    """

    def _extxyz_target(self):
        target = getattr(self, "_orig_trajectory", None)
        if isinstance(target, (str, Path)) and str(target).endswith((".extxyz", ".xyz")):
            return Path(target)
        return None

    def _traj_is_empty(self):
        target = self._extxyz_target()
        if target is None:
            return super()._traj_is_empty()
        return not target.exists() or target.stat().st_size == 0

    def _traj_write_image(self, description):
        target = self._extxyz_target()
        if target is not None:
            with open(writable_path(target), "a") as fd:
                write_packing(fd, self.atoms)
            return
        atoms = self.atoms
        radii = atoms.arrays.get("radius")
        if radii is None:
            return super()._traj_write_image(description)
        missing = object()
        saved = atoms.info.get(TRAJECTORY_RADIUS_KEY, missing)
        atoms.info[TRAJECTORY_RADIUS_KEY] = np.asarray(radii, dtype=float).tolist()
        try:
            return super()._traj_write_image(description)
        finally:
            if saved is missing:
                del atoms.info[TRAJECTORY_RADIUS_KEY]
            else:
                atoms.info[TRAJECTORY_RADIUS_KEY] = saved


def read_trajectory(path, index=":"):
    """Frames of a trajectory with their radii in ``arrays['radius']``.

    Reads ASE ``.traj`` files written by :class:`RadiiTrajectory` optimisers
    (radii in ``info['radius']``) and extxyz trajectories; ``index`` as
    ``ase.io.read``.  Returns a list of Atoms for a slice, else one Atoms.
    Frames without radii raise ``ValueError`` (give them radii with
    :func:`attach_radii`).
    """
    images = ase.io.read(path, index=index)
    single = isinstance(images, Atoms)
    for atoms in [images] if single else images:
        radii = atoms.info.pop(TRAJECTORY_RADIUS_KEY, None)
        if radii is not None and "radius" not in atoms.arrays:
            atoms.arrays["radius"] = _radii_for(atoms, radii, f"{path}: info['radius']")
        if "radius" not in atoms.arrays:
            raise ValueError(f"{path}: a frame has no radii (written by an optimiser "
                             "without them): use ase_granular.io.attach_radii(images, "
                             "reference_packing)")
    return images


def attach_radii(images, reference):
    """Give ``images`` (an Atoms or a list, e.g. an ASE optimiser's trajectory read back)
    the radii of ``reference`` (an Atoms with ``arrays['radius']``, or the radii).

    The usual recipe for ``ase.optimize`` optimisers, whose ``.traj`` frames do
    not keep custom arrays: ``attach_radii(ase.io.read("opt.traj", ":"),
    packing)``.  Returns ``images``, changed in place.
    """
    radii = reference.arrays.get("radius") if isinstance(reference, Atoms) else reference
    if radii is None:
        raise ValueError("the reference packing has no arrays['radius']")
    for atoms in [images] if isinstance(images, Atoms) else images:
        atoms.arrays["radius"] = _radii_for(atoms, radii, "the reference radii")
    return images


def _radii_for(atoms, radii, what):
    radii = np.array(radii, dtype=float)
    if radii.shape != (len(atoms),):
        raise ValueError(f"{what} have shape {radii.shape}, the frame has {len(atoms)} discs")
    if not np.all(np.isfinite(radii) & (radii > 0)):
        raise ValueError(f"{what} must be positive and finite")
    return radii


# ------------------------------------------------------------------ packings
def write_packing(path, atoms):
    """Write ``atoms`` (positions, ``arrays['radius']`` and any other numeric
    per-disc arrays, cell, pbc, ``atoms.info``) to ``path`` (a path, whose
    missing parent folders are created, or a text file open for writing) as
    extxyz, exactly.

    Raises ``ValueError``, before the file is opened, for a per-disc array that
    is not numeric or whose name the header cannot carry, and for an
    ``atoms.info`` item that would not be read back equal (see the module
    docstring): numbers, booleans, numeric arrays and one-line strings without
    backslashes that do not look like numbers or booleans are safe.

    Integer arrays must hold 32-bit integers, as which ASE's reader reads them
    back.  A calculator's results are not written (compute them again on the
    frame read back).  Several frames in one file: write each to the same open file
    (or ``ase.io.write(path, images, format='granular-extxyz')``).
    """
    text = _packing_text(atoms)
    with _text_file(path, "w") as f:
        f.write(text)


def _packing_text(atoms):
    """The exact extxyz frame of ``atoms`` (:func:`write_packing`), checked to read back."""
    if not isinstance(atoms, Atoms):
        raise TypeError(f"a packing frame is one ase.Atoms, got {type(atoms).__name__}")
    n = len(atoms)
    columns = [("species", "S", 1, np.array(atoms.get_chemical_symbols(), dtype=object)[:, None]),
               ("pos", "R", 3, atoms.positions)]
    for name, values in atoms.arrays.items():
        if name in ("numbers", "positions"):
            continue
        kind = {"f": "R", "i": "I", "u": "I"}.get(values.dtype.kind)
        if kind is None:
            raise ValueError(f"cannot write per-disc array {name!r} of dtype {values.dtype}")
        if not (isinstance(name, str) and _COLUMN_NAME.fullmatch(name)) \
                or name in ("species", "pos"):
            raise ValueError(f"cannot write per-disc array {name!r}: the extxyz Properties "
                             "header needs a name of letters, digits and _ (no ':', spaces, "
                             "quotes or '='), other than 'species' and 'pos'; rename it")
        int32 = np.iinfo(np.int32)
        if kind == "I" and values.size and (values.min() < int32.min or values.max() > int32.max):
            raise ValueError(f"cannot write per-disc array {name!r}: ASE's extxyz reader reads "
                             f"integer columns as 32-bit integers, and it holds {values.min()} "
                             f"to {values.max()}, beyond {int32.min} to {int32.max}; store it "
                             "elsewhere, or as floats (exact up to 2**53)")
        values = values.reshape(n, int(np.prod(values.shape[1:], dtype=int)))
        columns.append((name, kind, values.shape[1], values))
    lattice = " ".join(repr(float(x)) for x in atoms.cell.array.ravel())
    properties = ":".join(f"{name}:{kind}:{ncol}" for name, kind, ncol, _ in columns)

    def row(i):
        return " ".join(_exact(v) for _, _, _, values in columns for v in values[i])

    prefix = f'Lattice="{lattice}" Properties={properties}'
    info = _header_info(atoms, prefix, row(0) if n else None)
    return "".join([f"{n}\n{prefix} {info}\n", *(row(i) + "\n" for i in range(n))])


def _header_info(atoms, prefix, first_row):
    """The ``key=value`` text of ``atoms.info`` and pbc, checked to read back equal.

    Each item is parsed back alone, then all together, by ``ase.io.read`` of a
    one-disc frame with the real ``Lattice`` and ``Properties`` (and the first
    row), so that every rule of ASE's reader applies.
    """
    items = dict(atoms.info)
    for key in items:
        if not isinstance(key, str):
            raise ValueError(f"atoms.info key {key!r} is not a string: the extxyz header "
                             "holds string keys only; rename it")
    if "pbc" in items:
        if not _same(np.asarray(atoms.pbc), items["pbc"]):
            raise ValueError(f"atoms.info['pbc'] = {items['pbc']!r} differs from atoms.pbc, "
                             "which the extxyz header stores under that key; remove or rename it")
        del items["pbc"]

    from ase.io.extxyz import key_val_dict_to_str   # here: see ase_plugin on import order

    def read_back(info):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")    # ASE warns and skips what JSON cannot take
            text = key_val_dict_to_str(dict(info, pbc=atoms.pbc))
        body = (f"1\n{prefix} {text}\n{first_row}\n" if first_row is not None
                else f"0\n{prefix} {text}\n")
        try:
            return text, ase.io.read(io.StringIO(body), format="extxyz").info, None
        except Exception as err:   # the header does not parse
            return text, None, f"a file that cannot be read ({type(err).__name__}: {err})"

    for key, value in items.items():
        _, back, failure = read_back({key: value})
        if failure is None and key in back and _same(value, back[key]):
            continue
        dropped = failure is None and key not in back
        got = failure or (repr(back[key]) if not dropped else
                          "nothing (the reader drops the key or takes it for itself)")
        raise ValueError(f"atoms.info[{key!r}] = {value!r} cannot be stored in the extxyz "
                         f"header: it would read back as {got}. {_fix(key, value, dropped)}")
    text, back, failure = read_back(items)
    if failure or set(back) != set(items) or not all(_same(items[k], back[k]) for k in items):
        raise ValueError(f"the atoms.info items {sorted(items)} do not read back together from "
                         f"the extxyz header (got {failure or sorted(back)}); remove or rename "
                         "the offending ones")
    return text


def _fix(key, value, dropped):
    if any(c in key for c in '=\\"\'[]{} \t\r\n') or not key:
        return ("Rename the key to a non-empty name of letters, digits and _ (no '=', "
                "backslash, quotes, brackets or white space).")
    if dropped and not isinstance(value, complex):
        return (f"ASE's extxyz reader takes {key!r} for itself (a calculator result or a "
                "header field): rename the key, e.g. to 'info_' + key.")
    if isinstance(value, str):
        if "\n" in value or "\r" in value:
            return ("The header is one line: replace the line breaks, e.g. "
                    f"atoms.info[{key!r}] = value.replace('\\n', ' ').")
        if "\\" in value:
            return ("A backslash escapes the next character in the header: remove it or "
                    f"replace it, e.g. atoms.info[{key!r}] = value.replace('\\\\', '/').")
        return ("Use a one-line string of printable characters that does not look like a "
                "number or a boolean, or store the value elsewhere (e.g. a separate file).")
    return ("Store numbers, booleans, numeric arrays or one-line strings, or remove the key "
            f"(atoms.info.pop({key!r})) and store it elsewhere.")


def _same(written, read):
    """Whether an info value read back from the header is the value written."""
    if isinstance(written, str) or isinstance(read, str):
        return isinstance(written, str) and isinstance(read, str) and written == read
    if isinstance(written, dict) or isinstance(read, dict):
        return (isinstance(written, dict) and isinstance(read, dict) and set(written) == set(read)
                and all(_same(written[k], read[k]) for k in written))
    if written is None or read is None:
        return written is None and read is None
    try:
        a, b = np.asarray(written), np.asarray(read)
    except Exception:
        return False
    if a.dtype.kind in "biuf" and b.dtype.kind in "biuf":
        if a.shape != b.shape or (a.dtype.kind == "b") != (b.dtype.kind == "b") \
                or (a.dtype.kind == "f") != (b.dtype.kind == "f"):
            return False
        if a.dtype.kind == "f":
            return bool(np.array_equal(a, b.astype(a.dtype), equal_nan=True))
        return bool(np.array_equal(a, b))
    sequence = (list, tuple, np.ndarray)
    if isinstance(written, sequence) and isinstance(read, sequence):
        return len(written) == len(read) and all(_same(x, y) for x, y in zip(written, read))
    return False


def read_packing(path, index=-1):
    """Read a packing written by :func:`write_packing` (or any extxyz) with ASE.

    ``path`` is a path or a text file open for reading.  Raises ``ValueError``
    for an empty file, an ``index`` with no configuration, more than one
    configuration, and a ``radius`` column that is not numeric (strings,
    booleans) or not one value per disc.  An integer ``radius`` column is
    returned as floats; whether the radii are finite and positive is checked
    by the calculator.
    """
    text = path.read() if hasattr(path, "read") else None   # an open file: read it once
    label = getattr(path, "name", "<file>") if text is not None else path
    try:
        atoms = ase.io.read(path if text is None else io.StringIO(text), index=index,
                            format="extxyz")
    except StopIteration:
        if text is None:
            with open(path) as f:
                text = f.read()
        if not text.strip():
            raise ValueError(f"{label}: empty file, no configuration") from None
        raise ValueError(f"{label}: no configuration at index {index!r}") from None
    if not isinstance(atoms, Atoms):
        raise ValueError(f"{label}: expected one configuration")
    return _checked_radius(atoms, label)


def _checked_radius(atoms, label):
    """``atoms`` read from extxyz, its ``radius`` column checked numeric, one per disc,
    and made float (:func:`read_packing`, :func:`read_granular_extxyz`)."""
    if "radius" in atoms.arrays:
        radius = atoms.arrays["radius"]
        if radius.dtype.kind not in "iuf" or radius.ndim != 1:
            raise ValueError(f"{label}: column 'radius' holds {radius.dtype} values of shape "
                             f"{radius.shape}, not one number per disc: declare it as "
                             "radius:R:1 in Properties with numeric values")
        if radius.dtype != np.float64:
            atoms.arrays["radius"] = radius.astype(np.float64)
    return atoms


def _exact(value):
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def read_granular_extxyz(fd, index=-1):
    """ASE's reader of format ``'granular-extxyz'``, a multi-frame format.

    A generator of the frames of ``fd`` (a path or a text file) that ``index``
    (an int or a slice) selects, exactly as ASE's own ``extxyz`` reader selects
    them (``ase.io.read`` and ``ase.io.iread`` pass a slice), each with the
    ``radius`` checks of :func:`read_packing`.
    """
    from ase.io.extxyz import read_xyz   # here: see ase_plugin on import order

    label = getattr(fd, "name", "<file>") if hasattr(fd, "read") else fd
    for atoms in read_xyz(fd, index):
        yield _checked_radius(atoms, label)


def write_granular_extxyz(fd, images):
    """ASE's writer of format ``'granular-extxyz'``: each frame of ``images`` (an
    Atoms or a sequence of them, as ``ase.io.write`` passes) by :func:`write_packing`.

    Every frame is checked before the first is written.
    """
    frames = [images] if isinstance(images, Atoms) else list(images)
    texts = [_packing_text(atoms) for atoms in frames]
    with _text_file(fd, "w") as f:
        f.write("".join(texts))


@contextlib.contextmanager
def _text_file(file, mode):
    """``file`` itself if it is an open file, else ``open(file, mode)``, closed on exit
    (``mode`` may be binary, ``'rb'`` / ``'wb'``: the caller then handles bytes).

    A path opened for writing or appending gets its parent folders first
    (:func:`writable_path`).
    """
    if hasattr(file, "read" if "r" in mode else "write"):
        yield file
    else:
        if "r" not in mode:
            file = writable_path(file)
        with open(file, mode) as f:
            yield f


def writable_path(path):
    """``path`` as a :class:`~pathlib.Path`, its parent folders created if missing.

    Every writer of the package that takes a path calls this before it opens
    the file, so ``records="out/run1/records.csv"`` works in an empty folder.
    Raises ``ValueError`` naming the path when a parent exists but is a file.
    """
    path = Path(path)
    for parent in reversed(path.parents):
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"cannot write {str(path)!r}: {str(parent)!r} is a file, not a "
                             "folder; choose another path or remove that file")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


# ------------------------------------------------------------------ records
class RecordWriter:
    """Append records (flat dicts of numbers) to a ``.csv`` or ``.jsonl`` file.

    Each record is written as one line and flushed at once, so an interrupted
    run keeps every record already computed.  CSV takes its columns from the
    first record.  The file is created (with its missing parent folders) and
    emptied when the writer is made, so a bad path fails before any work.
    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.format = _record_format(self.path)
        self._file = open(writable_path(self.path), "w", newline="")
        self._csv = None

    def write(self, record):
        if self.format == "jsonl":
            self._file.write(json.dumps(json_safe(record)) + "\n")
        else:
            if self._csv is None:
                self._csv = csv.DictWriter(self._file, fieldnames=list(record))
                self._csv.writeheader()
            self._csv.writerow({key: _exact(value) for key, value in record.items()})
        self._file.flush()

    def close(self):
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_records(path):
    """Records from a file written by :class:`RecordWriter`: a list of dicts."""
    path = Path(path)
    if _record_format(path) == "jsonl":
        with open(path) as f:
            return [json.loads(line) for line in f if line.strip()]
    with open(path, newline="") as f:
        return [{key: _number(value) for key, value in row.items()} for row in csv.DictReader(f)]


def _record_format(path):
    suffix = path.suffix.lower()
    if suffix in (".jsonl", ".json"):
        return "jsonl"
    if suffix == ".csv":
        return "csv"
    raise ValueError(f"record files must end in .csv or .jsonl, got {path.name!r}")


def json_safe(value, *, strict=False):
    """``value`` ready for :func:`json.dumps`: numpy scalars made Python ones, in mappings,
    lists and tuples too (a mapping becomes a dict, a tuple a list, as JSON writes them).

    ``strict``: a non-finite float (NaN, infinite) becomes None, for strict JSON
    (``json.dumps(..., allow_nan=False)``: the sweep stores record such a figure
    as null); otherwise it stays, and ``json.dumps`` writes ``NaN`` or
    ``Infinity``.  Anything else (strings, bools, arrays) is returned as it is.
    The one sanitiser of the package's JSON: :class:`RecordWriter`'s lines and
    the sweep stores' records.
    """
    if isinstance(value, Mapping):
        return {key: json_safe(item, strict=strict) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item, strict=strict) for item in value]
    if isinstance(value, np.generic):
        value = value.item()
    if strict and isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _number(text):
    """A CSV field back as int, float, or (a word such as a method's name) the text."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


#: names this module gives from :mod:`ase_granular.jambashbulk` (which imports this
#: module, so not at import time: PEP 562)
_JAMBASHBULK = ("read_jambashbulk", "write_jambashbulk")


def __getattr__(name):
    if name in _JAMBASHBULK:
        from . import jambashbulk
        return getattr(jambashbulk, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

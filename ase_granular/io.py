"""Files: packings (extxyz) and records (CSV / JSON lines) (layer: IO).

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
"""
import csv
import io
import json
import re
import warnings
from pathlib import Path

import ase.io
import numpy as np
from ase import Atoms
from ase.io.extxyz import key_val_dict_to_str

#: per-disc array names written to the Properties header (which ':' and white space split)
_COLUMN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


# ------------------------------------------------------------------ packings
def write_packing(path, atoms):
    """Write ``atoms`` (positions, ``arrays['radius']`` and any other numeric
    per-disc arrays, cell, pbc, ``atoms.info``) to ``path`` as extxyz, exactly.

    Raises ``ValueError``, before the file is opened, for a per-disc array that
    is not numeric or whose name the header cannot carry, and for an
    ``atoms.info`` item that would not be read back equal (see the module
    docstring): numbers, booleans, numeric arrays and one-line strings without
    backslashes that do not look like numbers or booleans are safe.
    """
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
        values = values.reshape(n, int(np.prod(values.shape[1:], dtype=int)))
        columns.append((name, kind, values.shape[1], values))
    lattice = " ".join(repr(float(x)) for x in atoms.cell.array.ravel())
    properties = ":".join(f"{name}:{kind}:{ncol}" for name, kind, ncol, _ in columns)

    def row(i):
        return " ".join(_exact(v) for _, _, _, values in columns for v in values[i])

    prefix = f'Lattice="{lattice}" Properties={properties}'
    info = _header_info(atoms, prefix, row(0) if n else None)
    with open(path, "w") as f:
        f.write(f"{n}\n{prefix} {info}\n")
        for i in range(n):
            f.write(row(i) + "\n")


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

    Raises ``ValueError`` for an empty file, an ``index`` with no configuration,
    more than one configuration, and a ``radius`` column that is not numeric
    (strings, booleans) or not one value per disc.  An integer ``radius``
    column is returned as floats; whether the radii are finite and positive is
    checked by the calculator.
    """
    try:
        atoms = ase.io.read(path, index=index, format="extxyz")
    except StopIteration:
        with open(path) as f:
            empty = not any(line.strip() for line in f)
        if empty:
            raise ValueError(f"{path}: empty file, no configuration") from None
        raise ValueError(f"{path}: no configuration at index {index!r}") from None
    if not isinstance(atoms, Atoms):
        raise ValueError(f"{path}: expected one configuration")
    if "radius" in atoms.arrays:
        radius = atoms.arrays["radius"]
        if radius.dtype.kind not in "iuf" or radius.ndim != 1:
            raise ValueError(f"{path}: column 'radius' holds {radius.dtype} values of shape "
                             f"{radius.shape}, not one number per disc: declare it as "
                             "radius:R:1 in Properties with numeric values")
        if radius.dtype != np.float64:
            atoms.arrays["radius"] = radius.astype(np.float64)
    return atoms


def _exact(value):
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


# ------------------------------------------------------------------ records
class RecordWriter:
    """Append records (flat dicts of numbers) to a ``.csv`` or ``.jsonl`` file.

    Each record is written as one line and flushed at once, so an interrupted
    run keeps every record already computed.  CSV takes its columns from the
    first record.  Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.format = _record_format(self.path)
        self._file = open(self.path, "w", newline="")
        self._csv = None

    def write(self, record):
        if self.format == "jsonl":
            self._file.write(json.dumps(_plain(record)) + "\n")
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


def _plain(record):
    """numpy scalars -> Python numbers, for json."""
    return {key: value.item() if isinstance(value, np.generic) else value
            for key, value in record.items()}


def _number(text):
    try:
        return int(text)
    except ValueError:
        return float(text)

"""Files: packings (extxyz) and records (CSV / JSON lines) (layer: IO).

Packings are written as extended XYZ that ``ase.io.read`` reads back, with
every float printed by ``repr`` (shortest exact round trip), so positions,
radii, cell and ``atoms.info`` scalars come back bit for bit.  (ASE's own
extxyz writer prints per-atom columns with 8 decimals.)
"""
import csv
import json
from pathlib import Path

import ase.io
import numpy as np
from ase import Atoms
from ase.io.extxyz import key_val_dict_to_str


# ------------------------------------------------------------------ packings
def write_packing(path, atoms):
    """Write ``atoms`` (positions, ``arrays['radius']`` and any other numeric
    per-disc arrays, cell, pbc, ``atoms.info``) to ``path`` as extxyz, exactly."""
    columns = [("species", "S", 1, np.array(atoms.get_chemical_symbols(), dtype=object)[:, None]),
               ("pos", "R", 3, atoms.positions)]
    for name, values in atoms.arrays.items():
        if name in ("numbers", "positions"):
            continue
        kind = {"f": "R", "i": "I", "u": "I"}.get(values.dtype.kind)
        if kind is None:
            raise ValueError(f"cannot write per-disc array {name!r} of dtype {values.dtype}")
        values = values.reshape(len(atoms), -1)
        columns.append((name, kind, values.shape[1], values))
    lattice = " ".join(repr(float(x)) for x in atoms.cell.array.ravel())
    properties = ":".join(f"{name}:{kind}:{ncol}" for name, kind, ncol, _ in columns)
    info = dict(atoms.info, pbc=atoms.pbc)
    header = f'Lattice="{lattice}" Properties={properties} {key_val_dict_to_str(info)}'
    with open(path, "w") as f:
        f.write(f"{len(atoms)}\n{header}\n")
        for n in range(len(atoms)):
            f.write(" ".join(_exact(v) for _, _, _, values in columns for v in values[n]) + "\n")


def read_packing(path, index=-1):
    """Read a packing written by :func:`write_packing` (or any extxyz) with ASE."""
    atoms = ase.io.read(path, index=index, format="extxyz")
    if not isinstance(atoms, Atoms):
        raise ValueError(f"{path}: expected one configuration")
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

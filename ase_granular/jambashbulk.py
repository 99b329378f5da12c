"""jamBashBulk packings: the text files of the jamBashBulk code (layer: IO).

jamBashBulk (Van Hecke group, Leiden) writes a packing as a header line with
the lattice vectors, then ``x, y, R`` per disc.  :func:`read_jambashbulk`
and :func:`write_jambashbulk` read and write them exactly; ASE takes them as
format ``'jambashbulk'`` (:mod:`~ase_granular.ase_plugin`: extension
``.jbb``, and jamBashBulk's own ``.txt`` files by their content), and
:mod:`ase_granular.io` gives them under its name too.
"""
import io
import re

import numpy as np
from ase import Atoms

from .io import _text_file

#: a number as jamBashBulk prints it (fixed point), or in any notation Python reads
_JBB_NUMBER = r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|[-+]?(?:nan|inf)"
#: one ``name = value`` item of the header line, the value a number or ``{ a , b }``
_JBB_ITEM = re.compile(r"([A-Za-z]\w*)\s*=\s*(\{[^{}]*\}|[^\s,{}]+)")
#: this module's comment line with the cell thickness (jamBashBulk has no z)
_JBB_LZ = re.compile(rf"#.*?\base-granular\b.*?\bLz\s*=\s*({_JBB_NUMBER})")


def read_jambashbulk(fd):
    """Read a jamBashBulk packing: the lattice vectors and ``x, y, R`` per disc.

    The format (jamBashBulk, Van Hecke group, Leiden): optional ``#`` comment
    lines, a header line
    ``N = 16 ,L = ... ,L1= { L1x , L1y }  ,L2= { L2x , L2y }  ,P = ... ,P0= ... ,``
    with the lattice vectors as rows, ``L1 = (L / (1 + delta), 0)`` and
    ``L2 = (L alpha, L (1 + delta))`` (area ``L**2``, length units of the
    radii), then ``{``, one line ``x , y , R ,`` per disc, and ``}``.
    jamBashBulk prints long doubles (19 decimals); each number is read as the
    nearest double.

    The file is read as bytes: a UTF-8 byte-order mark is dropped, ``#``
    comment lines may hold any bytes (an author's name in Latin-1 comes back
    with U+FFFD for what is not UTF-8; comments are not returned), and every
    other line must be UTF-8 text with ASCII numbers.

    Parameters
    ----------
    fd : str, os.PathLike, binary or text file
        The packing file (jamBashBulk names them ``N16~P1e-3~0001.txt``);
        ``ase.io.read`` passes it opened in binary mode.

    Returns
    -------
    ase.Atoms
        Cell ``[[L1x, L1y, 0], [L2x, L2y, 0], [0, 0, Lz]]``,
        ``pbc = (True, True, False)``, positions ``(x, y, Lz / 2)`` (z is not
        part of the format; the model ignores it), ``arrays['radius'] = R``,
        symbols 'X'.  ``Lz`` is 1 (jamBashBulk's stresses are per area, so
        ASE's stress times ``Lz = 1`` is jamBashBulk's sigma), or the value of
        the ``# ase-granular ... Lz = ...`` comment that
        :func:`write_jambashbulk` writes.  ``info['pressure']`` and
        ``info['target_pressure']`` hold the header's ``P`` and ``P0``
        (energy per area) when present.

    Raises
    ------
    ValueError
        Naming the file and the problem, for a file without the header line,
        without ``N``, ``L1`` or ``L2``, with a value that is not a number,
        whose disc block does not hold ``3 N`` numbers between ``{`` and
        ``}``, or with bytes that are not UTF-8 outside ``#`` comments.
    """
    label = (getattr(fd, "name", None) or "<file>") if hasattr(fd, "read") else fd
    lines = _jbb_lines(fd, label)
    lz = 1.0
    for number, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith("#"):
            match = _JBB_LZ.match(stripped)
            if match:
                lz = _jbb_float(match.group(1), "Lz", label)
        elif stripped:
            break
    else:
        raise ValueError(f"{label}: no jamBashBulk header line (N = ... ,L1= {{ ... }} "
                         ",L2= {{ ... }} ...): not a jamBashBulk packing")
    header = dict(_JBB_ITEM.findall(lines[number]))
    missing = [name for name in ("N", "L1", "L2") if name not in header]
    if missing:
        raise ValueError(f"{label}: the header line {lines[number].strip()!r} has no "
                         f"{', '.join(missing)}: not a jamBashBulk packing")
    if not re.fullmatch(r"[0-9]+", header["N"]):
        raise ValueError(f"{label}: N = {header['N']!r} is not a number of discs")
    n = int(header["N"])
    L1, L2 = (_jbb_vector(header[name], name, label) for name in ("L1", "L2"))

    body = "\n".join(lines[number + 1:])
    start, end = body.find("{"), body.find("}")
    if start < 0 or end < start or body[:start].strip():
        raise ValueError(f"{label}: the disc block must follow the header line, "
                         "between '{' and '}'")
    if body[end + 1:].strip():
        raise ValueError(f"{label}: text after the disc block's closing '}}': one packing "
                         "per file")
    tokens = [t for t in re.split(r"[\s,]+", body[start + 1:end]) if t]
    if len(tokens) != 3 * n:
        raise ValueError(f"{label}: the header says N = {n} discs, so the disc block must "
                         f"hold {3 * n} numbers (x, y, R per disc); it holds {len(tokens)}")
    xyR = np.array([_jbb_float(t, "a disc coordinate or radius", label) for t in tokens],
                   dtype=np.float64).reshape(n, 3)

    cell = np.array([[L1[0], L1[1], 0.0], [L2[0], L2[1], 0.0], [0.0, 0.0, lz]])
    positions = np.column_stack([xyR[:, 0], xyR[:, 1], np.full(n, lz / 2)])
    atoms = Atoms(numbers=np.zeros(n, dtype=int), positions=positions, cell=cell,
                  pbc=(True, True, False))
    atoms.arrays["radius"] = xyR[:, 2].copy()
    for name, key in (("P", "pressure"), ("P0", "target_pressure")):
        if name in header:
            atoms.info[key] = _jbb_float(header[name], name, label)
    return atoms


def write_jambashbulk(fd, atoms, pressure=None, target_pressure=None):
    """Write ``atoms`` as a jamBashBulk packing, every number exactly.

    Each double is printed in fixed point with the shortest digits that read
    back to it (``numpy.format_float_positional(x, unique=True)``): jamBashBulk
    reads fixed point only, and :func:`read_jambashbulk` gives back x, y, the
    radii and the cell bit for bit.  The cell thickness ``Lz`` goes in a
    ``# ase-granular ... Lz = ...`` comment line (jamBashBulk has no z);
    z positions are not stored and read back as ``Lz / 2`` (as
    :func:`~ase_granular.packing.random_packing` places them).

    Parameters
    ----------
    fd : str, os.PathLike or text file
        A path's missing parent folders are created.
    atoms : ase.Atoms
        Cell ``[[L1x, 0, 0], [L2x, L2y, 0], [0, 0, Lz]]`` with ``L1x > 0`` and
        ``L2y > 0`` (jamBashBulk's lattice: the first vector along x),
        ``pbc = (True, True, False)``, finite positions and
        ``arrays['radius']``.  The header's ``L`` is ``sqrt(L1x L2y)``.
    pressure, target_pressure : float, optional
        The header's ``P`` and ``P0`` (energy per area; labels, not checked).
        None takes ``atoms.info['pressure']`` and
        ``atoms.info['target_pressure']`` (what :func:`read_jambashbulk`
        fills in), else leaves the item out of the header (jamBashBulk then
        keeps the ``P0`` of its own parameters).

    Raises
    ------
    ValueError
        Before the file is written, naming the problem and the fix, for a
        cell the format cannot hold, another pbc, missing or malformed radii
        and non-finite numbers.
    """
    if not isinstance(atoms, Atoms):
        raise TypeError(f"write_jambashbulk writes one ase.Atoms, got {type(atoms).__name__}")
    cell = atoms.cell.array
    if not np.all(np.isfinite(cell)):
        raise ValueError(f"the cell holds NaN or inf: {cell.tolist()}")
    off = {f"cell[{i}, {j}]": cell[i, j] for i, j in ((0, 1), (0, 2), (1, 2), (2, 0), (2, 1))
           if cell[i, j] != 0.0}
    if off:
        raise ValueError(f"jamBashBulk's lattice is L1 = (L1x, 0), L2 = (L2x, L2y) in the "
                         f"xy-plane, with the third cell vector (0, 0, Lz); this cell has "
                         f"{', '.join(f'{k} = {v!r}' for k, v in off.items())}.  Rotate the "
                         "packing so that its first cell vector lies along x and set the "
                         "out-of-plane parts to 0, or write extxyz instead")
    if not (cell[0, 0] > 0 and cell[1, 1] > 0 and cell[2, 2] != 0):
        raise ValueError(f"jamBashBulk's lattice needs L1x = cell[0, 0] > 0 and L2y = "
                         f"cell[1, 1] > 0 (L = sqrt(L1x L2y)) and Lz = cell[2, 2] != 0; got "
                         f"{cell[0, 0]!r}, {cell[1, 1]!r}, {cell[2, 2]!r}: reflect the packing "
                         "or swap the cell vectors")
    if tuple(bool(b) for b in atoms.pbc) != (True, True, False):
        raise ValueError(f"jamBashBulk packings are periodic in x and y only; pbc is "
                         f"{tuple(bool(b) for b in atoms.pbc)}: set "
                         "atoms.pbc = (True, True, False)")
    n = len(atoms)
    radius = atoms.arrays.get("radius")
    if radius is None:
        raise ValueError("no radii: jamBashBulk stores a radius per disc; set "
                         "atoms.arrays['radius'] (N positive floats)")
    if radius.dtype.kind not in "iuf" or radius.shape != (n,):
        raise ValueError(f"atoms.arrays['radius'] holds {radius.dtype} values of shape "
                         f"{radius.shape}: jamBashBulk needs one number per disc, shape ({n},)")
    xy = atoms.positions[:, :2]
    for name, values in (("positions", xy), ("radii", radius)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"the {name} hold NaN or inf: jamBashBulk stores finite numbers")
    f = _jbb_text
    area = float(cell[0, 0]) * float(cell[1, 1])
    side = np.sqrt(area) if np.isfinite(area) else np.sqrt(cell[0, 0]) * np.sqrt(cell[1, 1])
    header = (f"N = {n} ,L = {f(side)} ,L1= {{ {f(cell[0, 0])} , "
              f"{f(cell[0, 1])} }}  ,L2= {{ {f(cell[1, 0])} , {f(cell[1, 1])} }}  ,")
    for name, value, key in (("P", pressure, "pressure"),
                             ("P0", target_pressure, "target_pressure")):
        value = atoms.info.get(key) if value is None else value
        if value is None:
            continue
        try:
            header += f"{name}{' ' if name == 'P' else ''}= {f(float(value))} ,"
        except (TypeError, ValueError):
            raise ValueError(f"the {key} (jamBashBulk's {name}) must be a number, got "
                             f"{value!r}") from None
    lines = [f"# written by ase-granular (cell thickness Lz = {f(cell[2, 2])})", header, "{"]
    lines += [f"{f(x)} ,\t{f(y)} ,\t{f(r)} ,\t" for (x, y), r in zip(xy, radius.astype(float))]
    lines += ["}", "", ""]
    text = "\n".join(lines) + "\n"
    with _text_file(fd, "wb") as out:
        binary = isinstance(out, (io.RawIOBase, io.BufferedIOBase)) or \
            "b" in str(getattr(out, "mode", ""))
        out.write(text.encode("ascii") if binary else text)


def _jbb_lines(fd, label):
    """The lines of a jamBashBulk file (a path, a binary or a text file), decoded.

    A UTF-8 byte-order mark is dropped; ``#`` comment lines are decoded with
    U+FFFD for bytes that are not UTF-8 (an author's name in Latin-1), every
    other line strictly as UTF-8, whose failure is a ``ValueError`` naming
    the file, the line and the byte.
    """
    try:
        with _text_file(fd, "rb") as f:
            data = f.read()
    except UnicodeDecodeError as err:     # a text file object whose encoding fails
        raise ValueError(f"{label}: the file is not text in its encoding ({err}); pass the "
                         "path, or the file opened in binary mode ('rb')") from None
    if isinstance(data, str):             # a text file object: its characters, as UTF-8
        data = data.encode("utf-8", errors="surrogateescape")
    if not isinstance(data, bytes):
        raise TypeError(f"{label}: read() gave {type(data).__name__}, not bytes or str")
    lines = []
    for number, raw in enumerate(data.removeprefix(b"\xef\xbb\xbf").splitlines(), 1):
        if raw.lstrip().startswith(b"#"):
            lines.append(raw.decode("utf-8", errors="replace"))
            continue
        try:
            lines.append(raw.decode("utf-8"))
        except UnicodeDecodeError as err:
            raise ValueError(f"{label}: line {number} holds the byte "
                             f"{raw[err.start:err.start + 1]!r} (column {err.start + 1}), "
                             "which is not UTF-8 text; outside '#' comment lines a "
                             "jamBashBulk file holds ASCII numbers and punctuation") from None
    return lines


def _jbb_text(value):
    """A double in fixed point with the shortest digits that read back to it."""
    return np.format_float_positional(float(value), unique=True, trim="0")


def _jbb_float(text, what, label):
    if not re.fullmatch(_JBB_NUMBER, text):
        raise ValueError(f"{label}: {what} = {text!r} is not a number")
    return float(text)


def _jbb_vector(text, name, label):
    values = [t for t in re.split(r"[\s,]+", text.strip("{} \t")) if t]
    if len(values) != 2:
        raise ValueError(f"{label}: {name} = {text!r} must be a 2D vector {{ x , y }}")
    return [_jbb_float(t, name, label) for t in values]

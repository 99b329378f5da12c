"""The package as an ASE plugin: its calculator and file formats (layer: ASE face).

``pyproject.toml`` registers this module with ASE's two entry-point groups:

- ``ase.plugins``: :data:`__ase_plugins__`, a ``CalculatorPlugin`` named
  ``granular`` for :class:`~ase_granular.GranularCalculator`, which
  ``ase info --plugins`` lists;
- ``ase.ioformats``: one ``ExternalIOFormat`` per file format, which
  ``ase.io.read`` and ``ase.io.write`` then take by name (``format=``) and,
  where one is given, by extension or content:

  - ``jambashbulk``: jamBashBulk packings
    (:func:`~ase_granular.jambashbulk.read_jambashbulk`,
    :func:`~ase_granular.jambashbulk.write_jambashbulk`); extension ``.jbb`` (ASE has
    none of that name), and jamBashBulk's own ``.txt`` files are recognised by
    their header line;
  - ``granular-extxyz``: the package's exact extxyz
    (:func:`~ase_granular.io.read_granular_extxyz`,
    :func:`~ase_granular.io.write_granular_extxyz`, frame by frame
    :func:`~ase_granular.io.write_packing`), by name only: its files are
    plain extxyz, which keep ASE's ``.extxyz`` / ``.xyz`` and ASE's own
    reader reads.  Several frames a file (code ``+F``): ``index`` selects
    them as for ASE's ``extxyz``.  ``jambashbulk`` holds one packing a file
    (code ``1``): ASE gives it for ``index`` 0, -1 or ``':'``.

The readers and writers live in :mod:`ase_granular.jambashbulk` and
:mod:`ase_granular.io`, which ASE's ``ase.io`` imports when a file is read or
written (``module=`` of each format).  ASE's newer plugin collection (``ase._4.plugins``, behind
``ase info --formats``) looks them up in this module instead, under the
same names, ``read_<format>`` and ``write_<format>``: this module forwards
those names to the modules of the formats.

ASE loads the ``ase.ioformats`` entry points while ``ase.io.formats`` is
still being imported, and the ``ase.plugins`` ones while ``ase._4.plugins``
is.  So this module imports nothing at the top but ``ase.utils.plugins`` (a
module of named tuples), and gives :data:`__ase_plugins__` and the forwarded
functions on first access (PEP 562 ``__getattr__``), when ASE's plugin
classes and :mod:`ase_granular.io` are importable.  (Importing it imports
the package, which must therefore not import, at module level, ASE names
that ``ase.io.formats`` defines after it registers external formats: a test
imports ``ase.io`` first, in a fresh process.)
"""
from ase.utils.plugins import ExternalIOFormat

#: the citation ASE shows with the calculator
CITATION = ("ase-granular, an ASE calculator for 2D soft discs on sheared periodic cells; "
            "the soft-disc model and jamming protocol of C. S. O'Hern, L. E. Silbert, "
            "A. J. Liu and S. R. Nagel, Phys. Rev. E 68, 011306 (2003)")

#: jamBashBulk packings: ``.jbb``, and jamBashBulk's own ``.txt`` files recognised by
#: their header line (``N = 16 ,L = ... ,L1= {``, after a UTF-8 byte-order mark and
#: ``#`` comment lines, if any).  One packing a file (``1``); read as bytes (``B``:
#: ASE opens the file in binary mode), so that comments may hold any bytes (an
#: author's name in Latin-1) and the reader names the file for what it cannot read
jambashbulk = ExternalIOFormat(
    desc="jamBashBulk packing of 2D discs (lattice vectors, x y R per disc)",
    code="1B",
    module="ase_granular.jambashbulk",
    ext=["jbb"],
    magic_regex=(rb"(?:\xef\xbb\xbf)?\s*(?:#[^\n]*\n\s*)*"
                 rb"N\s*=\s*\d+\s*,\s*L\s*=[^\n]*?L1\s*=\s*\{"),
)

#: the package's exact extxyz (every float by repr, radii included); no extension
#: of its own: its files are extxyz, which ASE's ``extxyz`` format reads as well.
#: Several frames a file (``+``), as the optimisers' extxyz trajectories hold them:
#: ``index`` selects them as for ASE's ``extxyz``
granular_extxyz = ExternalIOFormat(
    desc="Extended XYZ of a granular packing, every float exact (ase-granular)",
    code="+F",
    module="ase_granular.io",
)


#: functions forwarded for ASE's plugin collection, and the module of each
_IO_FUNCTIONS = {"read_jambashbulk": "jambashbulk", "write_jambashbulk": "jambashbulk",
                 "read_granular_extxyz": "io", "write_granular_extxyz": "io"}


def __getattr__(name):
    if name in _IO_FUNCTIONS:
        import importlib
        return getattr(importlib.import_module(f"ase_granular.{_IO_FUNCTIONS[name]}"), name)
    if name != "__ase_plugins__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from ase._4.plugins.plugin import CalculatorPlugin

    plugins = frozenset({CalculatorPlugin("granular", citation=CITATION,
                                          implementation="ase_granular.GranularCalculator")})
    globals()["__ase_plugins__"] = plugins
    return plugins

"""Sphinx configuration of the ase-granular documentation.

Build from the repository root:

    python -m pip install -e ".[docs]"
    python -m sphinx -b html docs docs/_build/html

CI (``.ci/run``) builds with ``-W --keep-going``: any warning fails.
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))   # autodoc imports ase_granular from this checkout

project = "ase-granular"
author = "the ase-granular maintainers"
copyright = "the ase-granular maintainers, MIT licence"
_match = re.search(r'^version\s*=\s*"([^"]+)"', (ROOT / "pyproject.toml").read_text(), re.M)
release = version = _match.group(1) if _match else ""

extensions = [
    "myst_parser",            # the Markdown pages
    "sphinx.ext.autodoc",     # the API reference from the docstrings
    "sphinx.ext.napoleon",    # numpy-style Parameters / Returns sections
    "sphinx.ext.mathjax",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_static"]

# MyST: $...$ and $$...$$ maths, anchors for the headings of every page (links
# such as theory.md#the-list-reuse-bound)
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3

# numpy docstrings only
napoleon_google_docstring = False
napoleon_numpy_docstring = True

autodoc_member_order = "bysource"
# the sweep package needs Dask only inside its functions; mocked so that the
# docs never need the distributed extra
autodoc_mock_imports = ["dask", "distributed"]

# the maths renders offline: MathJax bundled in docs/_static (its README says
# which file of which release), no CDN
html_static_path = ["_static"]
mathjax_path = "mathjax/tex-svg-full.js"
mathjax3_config = {"options": {"enableMenu": False}}

html_theme = "alabaster"
html_title = f"ase-granular {release}"

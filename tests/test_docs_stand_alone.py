"""The documentation stands alone: everything it points to is in the repository.

Over the README, ``docs/`` (Markdown, reST and the figures script), the
package's docstrings (the API reference is built from them), the examples,
the benchmarks and ``pyproject.toml``:

- every relative Markdown link names a file of the repository;
- no path leads outside it (a parent of the checkout, a scratch folder of
  one machine, notes that are not in the repository);
- no internal tracker number ("issue 14", "issue #3"): a reader has no tracker;
- no stamp says "uncommitted": a stamp names the commit that reproduces what
  it stamps;
- in the README and ``docs/*.md``, no figure is credited to code that is not
  in the repository ("a scratch script", "not in the repository", "not
  committed", "not recorded in the repository", "never committed"): a stamp
  names the study or script that reproduces it (the words are matched across
  a line break);
- no control character (a backslash escape such as ``\\theta`` written
  through a string that turned it into a tab).
"""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEXT_FILES = sorted(
    [ROOT / "README.md", ROOT / "pyproject.toml"]
    + [p for p in (ROOT / "docs").glob("*") if p.suffix in (".md", ".rst", ".py")]
    + list((ROOT / "ase_granular").rglob("*.py"))
    + list((ROOT / "examples").rglob("*.py")) + list((ROOT / "examples").rglob("*.md"))
    + [p for p in (ROOT / "benchmarks").rglob("*.py") if "results" not in p.parts])
LINK = re.compile(r"\]\(([^)\s]+)\)")
OUTSIDE = re.compile(r"\.\./shared|\.\./\.library|/work/|/tmp/|DESIGN-NOTES|ANCHORS\.md"
                     r"|the original note")
#: a figure credited to code a reader cannot run (README and docs/*.md; across line breaks)
_GAP = r"[\s>]+"                  # a space, or a line break (inside a quote block too)
UNREPRODUCIBLE = re.compile(rf"scratch{_GAP}scripts?|not{_GAP}in{_GAP}the{_GAP}repository"
                            rf"|not{_GAP}committed|not{_GAP}recorded{_GAP}in{_GAP}the"
                            rf"{_GAP}repository|never{_GAP}committed", re.I)
TRACKER = re.compile(r"\bissues?\s*#?\d+|\bitem \d+ at\b", re.I)


def _lines(path):
    return path.read_bytes().decode("utf-8").split("\n")     # a lone CR stays visible


def _relative(path):
    return path.relative_to(ROOT).as_posix()


def test_the_files_are_found():
    names = {_relative(p) for p in TEXT_FILES}
    assert {"README.md", "docs/theory.md", "docs/performance.md", "docs/workflows.md",
            "ase_granular/calculator.py"} <= names


@pytest.mark.parametrize("path", [p for p in TEXT_FILES if p.suffix == ".md"], ids=_relative)
def test_relative_links_name_files_of_the_repository(path):
    missing = []
    for number, line in enumerate(_lines(path), 1):
        for target in LINK.findall(line):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue                      # a web address, or an anchor of this page
            name = target.split("#")[0]
            if name and not (path.parent / name).exists():
                missing.append(f"{_relative(path)}:{number}: {target}")
    assert not missing, "links to files that are not in the repository:\n" + "\n".join(missing)


@pytest.mark.parametrize("path", TEXT_FILES, ids=_relative)
def test_no_path_outside_the_repository_no_tracker_numbers_no_uncommitted_stamps(path):
    found = []
    for number, line in enumerate(_lines(path), 1):
        for what, pattern in (("a path outside the repository", OUTSIDE),
                              ("an internal tracker number", TRACKER)):
            if pattern.search(line):
                found.append(f"{_relative(path)}:{number}: {what}: {line.strip()}")
        if re.search(r"[\x00-\x08\x0b-\x1f]" if path.suffix == ".py" else r"[\x00-\x1f]", line):
            found.append(f"{_relative(path)}:{number}: a control character (an escape "
                         f"written unescaped?): {line.strip()!r}")
        if path.suffix in (".md", ".rst") and "uncommitted change" in line:
            found.append(f"{_relative(path)}:{number}: a stamp with uncommitted changes: "
                         f"{line.strip()}")
    assert not found, "\n".join(found)


DOCS = [p for p in TEXT_FILES if p.suffix == ".md"
        and (p.parent == ROOT / "docs" or p == ROOT / "README.md")]


@pytest.mark.parametrize("text, found", [
    ("measured by a scratch script", True), ("Scratch scripts, not\n> committed", True),
    ("by scripts that are not in the repository", True),
    ("a script not in\nthe repository", True),
    ("a script that was not in\n> the repository", True),
    ("the runs are not recorded in\n> the repository", True),
    ("by a script that was never\ncommitted", True),
    ("the runs are recorded in the study", False),
    ("the script committed at a5cf8d7", False),
    ("`benchmarks/assembly.py`, in the repository", False), ("scratch space, overwritten", False)])
def test_the_pattern_of_unreproducible_figures(text, found):
    assert bool(UNREPRODUCIBLE.search(text)) is found


@pytest.mark.parametrize("path", DOCS, ids=_relative)
def test_no_figure_is_credited_to_code_outside_the_repository(path):
    text = path.read_text(encoding="utf-8")
    found = [f"{_relative(path)}:{text.count(chr(10), 0, m.start()) + 1}: "
             f"{' '.join(text[max(0, m.start() - 60):m.end() + 20].split())}"
             for m in UNREPRODUCIBLE.finditer(text)]
    assert not found, ("figures credited to code that is not in the repository (commit "
                       "the script as a study and stamp its command):\n" + "\n".join(found))


def test_the_maths_renders_offline_from_a_bundled_mathjax():
    """The built pages load MathJax from the docs' own static files, not a CDN."""
    namespace = {"__file__": str(ROOT / "docs" / "conf.py")}
    exec(compile((ROOT / "docs" / "conf.py").read_text(), "conf.py", "exec"), namespace)
    path = namespace["mathjax_path"]
    assert not re.match(r"[a-z]+:|//", path), path
    assert "_static" in namespace["html_static_path"]
    assert (ROOT / "docs" / "_static" / path).is_file()
    assert (ROOT / "docs" / "_static" / "mathjax" / "LICENSE").is_file()


@pytest.mark.parametrize("path", sorted((ROOT / "docs").glob("*.png")), ids=_relative)
def test_every_figure_carries_a_stamp_naming_a_commit(path):
    """The PNG text chunk ``Stamp`` (written by ``docs/make_figures.py``): a commit that
    reproduces the figure, never "uncommitted"."""
    from helpers import png_text
    stamp = png_text(path).get("Stamp")
    assert stamp, f"{_relative(path)} carries no stamp (python docs/make_figures.py stamps it)"
    assert "uncommitted" not in stamp, f"{_relative(path)}: {stamp}"
    assert re.search(r"\bcommit [0-9a-f]{7,}\b", stamp), f"{_relative(path)}: {stamp}"


def test_a_stamp_names_the_files_that_differ_from_its_commit(tmp_path):
    """The harness' and the figures script's stamps: the commit, and by name each tracked
    file that differs from it (the first of them once lost its first letter to a strip)."""
    import subprocess
    import sys
    sys.path.insert(0, str(ROOT))
    from benchmarks.study import changed_files, commit_text, git_commit

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)
    git("init", "-q")
    for name in ("a.py", "b.py"):
        (tmp_path / name).write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "m")
    assert changed_files(tmp_path) == []
    commit = git_commit(tmp_path)
    assert commit_text(commit, []) == commit
    for name in ("a.py", "b.py"):
        (tmp_path / name).write_text("x = 2\n")
    assert changed_files(tmp_path) == ["a.py", "b.py"]
    assert "a.py, b.py" in commit_text(commit, changed_files(tmp_path))

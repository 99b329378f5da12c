"""The first-compile notice (ase_granular.jit): one line on a cold cache, nothing from a warm one."""
import os
import subprocess
import sys
from pathlib import Path

from ase_granular.jit import NOTICE

ROOT = Path(__file__).resolve().parent.parent
# two compiled functions of the package (two compilations, one notice), then one from the cache
SCRIPT = """
import numpy as np
from ase_granular.cell import deformation_norm, inverse_2x2
inverse_2x2(np.eye(2))
deformation_norm(np.eye(2), 2.0 * np.eye(2))
inverse_2x2(3.0 * np.eye(2))
print("done")
"""


def run(cache, prefix=""):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", prefix + SCRIPT], env=env, capture_output=True,
                          text=True, timeout=300, check=True)


def test_one_line_on_first_compilation_and_silence_from_the_cache(tmp_path):
    cold = run(tmp_path)
    assert cold.stdout.strip() == "done"
    assert cold.stderr.splitlines().count(NOTICE) == 1, cold.stderr
    warm = run(tmp_path)
    assert warm.stdout.strip() == "done"
    assert NOTICE not in warm.stderr, warm.stderr



def test_a_closed_stderr_does_not_break_the_compilation(tmp_path):
    """The notice is printed from inside numba's compile event, where an exception would
    fail the compilation (and the call): with file descriptor 2 closed it is dropped."""
    done = run(tmp_path, prefix="import os\nos.close(2)\n")
    assert done.stdout.strip() == "done"

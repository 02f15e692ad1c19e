"""shared.jit: a cached kernel is compiled afresh when a module it calls changes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LAW = """
from shared.jit import kernel
GAIN = {gain}

@kernel()
def law(x):
    return x + {offset}
"""

TICK = """
import law
from shared.jit import kernel

@kernel(law)
def tick(x):
    return law.law(x) * law.GAIN
"""


def _tick(directory: Path) -> tuple[float, str]:
    """tick(1.0) in a fresh process, and whether it came from numba's cache."""
    code = "import tick; v = tick.tick(1.0); print(v, bool(tick.tick.stats.cache_hits))"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(directory), str(ROOT)])}
    out = subprocess.run([sys.executable, "-c", code], cwd=directory, env=env,
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), out[1]


def test_a_kernel_follows_the_law_and_the_constant_it_calls(tmp_path: Path) -> None:
    (tmp_path / "law.py").write_text(LAW.format(gain=1, offset=1.0))
    (tmp_path / "tick.py").write_text(TICK)
    assert _tick(tmp_path) == (2.0, "False")
    assert _tick(tmp_path) == (2.0, "True")  # cached
    # The law's file changes (the same size: numba's own stamp is mtime and size).
    (tmp_path / "law.py").write_text(LAW.format(gain=3, offset=5.0))
    assert _tick(tmp_path) == (18.0, "False")
    assert _tick(tmp_path) == (18.0, "True")

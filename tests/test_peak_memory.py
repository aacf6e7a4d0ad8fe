"""The reported peak memory is the process's own, not inherited from the process that started it."""

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

_CHILD = ("import resource; from radiosity.memory import peak_resident_bytes; "
          "print(peak_resident_bytes(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)")


def test_peak_of_a_child_started_by_a_large_parent():
    """A parent holding 600 MB starts a small child: Linux's ``ru_maxrss`` of the child keeps the
    parent's high-water mark across ``exec``; ``peak_resident_bytes`` must not."""
    ballast = np.ones(600 * 2**20 // 8)  # resident: every page written
    proc = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    peak, maxrss = map(int, proc.stdout.split())
    assert ballast.sum() > 0
    assert peak < 300 * 2**20, (peak, maxrss)

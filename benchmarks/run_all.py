"""`make bench`: every benchmark of the project, one after the other (numbers are printed, not asserted)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

for script in ("engine.py", "scenes.py"):
    path = HERE / script
    if path.exists():
        print(f"\n===== {script} =====", flush=True)
        subprocess.run([sys.executable, str(path), *sys.argv[1:]], check=False)

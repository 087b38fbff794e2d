"""Inference needs no simulator: importing semreg.online (its command layer included) pulls
in neither semreg.sim nor evaluation (the commands import the demo lazily, when run)."""

from __future__ import annotations

import subprocess
import sys


def test_online_imports_no_simulator() -> None:
    code = (
        "import sys, semreg.online, semreg.online.cli, semreg.online.run_dir;"
        "bad = [m for m in sys.modules if m.startswith(('semreg.sim', 'evaluation'))];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr

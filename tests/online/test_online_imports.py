"""Inference needs no simulator: importing semreg.online pulls in neither semreg.sim nor
evaluation (the demo module imports them lazily, inside its functions)."""

from __future__ import annotations

import subprocess
import sys


def test_online_imports_no_simulator() -> None:
    code = (
        "import sys, semreg.online, semreg.online.cli, semreg.online.demo;"
        "bad = [m for m in sys.modules if m.startswith(('semreg.sim', 'evaluation'))];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr

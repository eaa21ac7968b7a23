"""shield/ is standalone: importing it pulls in numpy only (no casadi / OSQP / torch / env / planner)."""

from __future__ import annotations

import subprocess
import sys


def test_import_is_numpy_only():
    """Importing every shield module except mpc loads none of casadi, osqp, torch, env, planner, perception."""
    code = (
        "import sys; import shield, cavshield.shield.ops, cavshield.shield.params, cavshield.shield.actions, cavshield.shield.safe_distance, "
        "cavshield.shield.reachability, cavshield.shield.lane_change, cavshield.shield.emergency, cavshield.shield.mapping, cavshield.shield.priority, cavshield.shield.bench; "
        "bad = [m for m in ('casadi', 'osqp', 'torch', 'env', 'planner', 'perception', 'z3') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr

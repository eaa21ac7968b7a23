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


HEAVY = ("torch", "z3", "cvc5", "casadi", "osqp", "cvxpy", "numba", "scipy")


def test_package_import_loads_no_heavy_dependency():
    """`import cavshield.shield` (and `cavshield.shield.mpc`, `mpc_problem`, `mpc_reference` themselves) loads none of torch, z3, cvc5, casadi,
    osqp, cvxpy, numba, scipy: the MPC's solvers are imported inside its functions only."""
    code = (
        "import sys, cavshield.shield, cavshield.shield.mapping, cavshield.shield.mpc, cavshield.shield.mpc_problem, cavshield.shield.mpc_reference; "
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {set(HEAVY)!r}))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]", result.stdout


def test_heavy_import_check_can_fail():
    """Negative control: the same check sees cvxpy once the cvxpy reference QP is built."""
    code = (
        "import sys; from cavshield.shield.mpc_reference import CvxpyLaneChangeQP; from cavshield.shield.params import "
        "ShieldParams; CvxpyLaneChangeQP(ShieldParams()); "
        f"print(sorted({{m.split('.')[0] for m in sys.modules if m.split('.')[0] in {set(HEAVY)!r}}}))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "cvxpy" in result.stdout

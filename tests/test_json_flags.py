"""Every command with ``--json`` refuses a missing folder before it starts working, naming the flag."""

from __future__ import annotations

import subprocess
import sys

import pytest

MODULES = (
    "cavshield.proofs",
    "cavshield.shield.bench",
    "cavshield.env.bench",
    "cavshield.planner.bench",
    "cavshield.planner.frontier",
)


@pytest.mark.parametrize("module", MODULES)
def test_missing_json_folder_is_a_usage_error(module, tmp_path):
    target = tmp_path / "no-such-folder" / "out.json"
    done = subprocess.run(
        [sys.executable, "-m", module, "--json", str(target)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 2, done.stderr
    assert "--json" in done.stderr and "does not exist" in done.stderr
    assert not target.parent.exists()

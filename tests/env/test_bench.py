"""cavshield.env.bench runs end to end and writes its JSON (slow: it times highway-env)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_bench_quick(tmp_path):
    """`python -m cavshield.env.bench --quick --repeats 1 --json PATH` exits 0 and reports every figure."""
    out = tmp_path / "bench.json"
    result = subprocess.run(
        [sys.executable, "-m", "cavshield.env.bench", "--quick", "--repeats", "1", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    payload = json.loads(out.read_text())
    assert payload["highway_env"]["vehicle_steps_per_s"] > 0
    assert all(r["vehicle_steps_per_s"] > 0 for r in payload["ours"])
    assert payload["peak_memory"]["peak_mib"] > 0
    assert "ratio" in result.stdout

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


def test_flat_stretch_of_a_sweep():
    """The flat stretch grows from the cheapest point while the CPU cost stays within FLAT_FACTOR of it."""
    from cavshield.env.bench import FLAT_FACTOR, _flat_until

    # costs 8000, 600, 300, 250, 260, 400 ns: 1.5 x 250 = 375, so points 2..4 are flat (600 and 400 are not)
    points = [{"cpu_ns_per_vehicle_step": c} for c in (8000.0, 600.0, 300.0, 250.0, 260.0, 400.0)]
    assert FLAT_FACTOR == 1.5
    assert _flat_until(points, "batch") == (2, 4)
    assert _flat_until(points[:1], "batch") == (0, 0)

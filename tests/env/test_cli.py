"""`cavshield simulate` as a subprocess: runs, prints the table, writes JSON; bad input exits non-zero."""

from __future__ import annotations

import json
import subprocess
import sys


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "cavshield.cli", "simulate", *args], capture_output=True, text=True, timeout=120
    )


def test_simulate_smoke(tmp_path):
    """A short run exits 0, names its hook, prints the metrics table and writes parsable JSON."""
    out = tmp_path / "m.json"
    result = run_cli("--steps", "30", "--seed", "1", "--batch", "2", "--json", str(out), "--no-progress")
    assert result.returncode == 0, result.stderr
    assert "average velocity [m/s]" in result.stdout
    assert ("UNSHIELDED" in result.stdout) or ("shielded" in result.stdout)
    payload = json.loads(out.read_text())
    assert payload["steps"] == 30 and len(payload["per_episode"]["mean_speed"]) == 2
    assert payload["batch_mean"]["mean_speed"] > 0


def test_simulate_bad_arguments():
    """Out-of-range arguments give a clear error and exit status 2."""
    for args in (
        ["--cav-ratio", "1.5"],
        ["--density", "-1"],
        ["--steps", "0"],
        ["--scenario", "city"],
        ["--comfort-threshold", "0"],
    ):
        result = run_cli(*args, "--no-progress")
        assert result.returncode == 2, args
        assert "error" in result.stderr.lower()


def test_simulate_errors_name_the_flag(capsys):
    """A bad value, also one that only a configuration's cross-field check catches, is reported under its flag."""
    from cavshield.cli import main

    for args, flag in (
        (["--density", "-1"], "--density"),
        (["--density", "5"], "--density"),  # FreewayConfig: too dense to place the vehicles
        (["--n-vehicles", "0"], "--n-vehicles"),
        (["--lanes", "0"], "--lanes"),
        (["--hard-brake-rate", "20"], "--hard-brake-rate"),  # SimConfig: rate × dt > 1
        (["--seed", "-1"], "--seed"),
    ):
        assert main(["simulate", *args, "--no-progress"]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and flag in err and "Config." not in err, (args, err)

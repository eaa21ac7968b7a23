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


def test_sweep_smoke(tmp_path):
    """A tiny sweep prints both controllers, the flow ceiling and ACCEPTANCE lines, and writes JSON and CSV."""
    out_json, out_csv = tmp_path / "s.json", tmp_path / "s.csv"
    result = run_cli(
        "--sweep", "cav_ratio=0,1", "--density", "0.9", "--episodes", "2", "--steps", "20",
        "--json", str(out_json), "--csv", str(out_csv), "--no-progress",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "cooperative" in result.stdout and "idm" in result.stdout
    assert "ceiling" in result.stdout and result.stdout.count("ACCEPTANCE") >= 3
    payload = json.loads(out_json.read_text())
    assert len(payload["cells"]) == 4 and payload["config"]["episodes"] == 2
    assert all(cell["unsafe"] == 0 for cell in payload["cells"])
    assert out_csv.read_text().splitlines()[0].startswith("controller,cav_ratio,density")


def test_sweep_bad_flags_name_the_flag():
    """Bad sweep values exit 2 with an error naming the flag."""
    for args, flag in (
        (["--sweep", "speed=0,1"], "--sweep"),
        (["--sweep", "cav_ratio=0,1.5"], "--sweep"),
        (["--sweep", "cav_ratio=0,1", "--density", "0.3,x"], "--density"),
        (["--sweep", "cav_ratio=0,1", "--episodes", "0"], "--episodes"),
        (["--density", "0.3,0.6"], "--density"),
        (["--csv", "x.csv"], "--csv"),
    ):
        result = run_cli(*args, "--no-progress")
        assert result.returncode == 2, args
        assert flag in result.stderr, (args, result.stderr)


def test_shield_config_flag_reaches_the_run_and_the_sweep(tmp_path):
    """--shield-config realistic runs under b_other = 9 (printed; the sweep's JSON records it), a
    verify-format file is accepted as it is, --no-declared-brake is recorded, and a bad spec names the flag."""
    result = run_cli("--shield-config", "realistic", "--steps", "10", "--no-progress")
    assert result.returncode == 0, result.stderr
    assert "b_other 9 m/s^2, declared leader bounds used" in result.stdout
    path = tmp_path / "c.toml"
    path.write_text('preset = "realistic"\n[grid]\nn_speed = 11\n')
    out = tmp_path / "s.json"
    result = run_cli(
        "--sweep", "cav_ratio=1", "--density", "0.9", "--episodes", "1", "--steps", "10",
        "--shield-config", str(path), "--no-declared-brake", "--json", str(out), "--no-progress",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    shield = json.loads(out.read_text())["config"]["shield"]
    assert shield["brake_other"] == 9.0 and shield["use_declared_brake"] is False
    bad = run_cli("--shield-config", str(tmp_path / "missing.toml"), "--steps", "1", "--no-progress")
    assert bad.returncode == 2 and "--shield-config" in bad.stderr


def test_simulate_with_lane_change_plans_broadcasts_commitments_and_audits_plans(tmp_path):
    """With ``lane_change_plans`` the CAVs merging out of the dropped lane start verified plans, broadcast them as
    commitments (their followers' feed-forward) and the audit judges each planned step by its plan: 0 unsafe
    actions. (Regression: simulate audited planned steps by rule 1's fixed profile and printed 25 unsafe.)"""
    path = tmp_path / "plans.toml"
    path.write_text('preset = "paper"\nlane_change_plans = true\n')
    result = run_cli(
        "--scenario", "lane-drop", "--shield-config", str(path), "--cav-lanes", "mobil", "--batch", "2",
        "--steps", "400", "--no-progress",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    rows = {line.rsplit(None, 1)[0].strip(): line.rsplit(None, 1)[1] for line in result.stdout.splitlines()[3:]}
    assert int(rows["unsafe actions executed"]) == 0
    assert int(rows["verified lane-change plans committed"]) > 0
    assert int(rows["CAV-steps with a leader's commitment as feed-forward"]) > 0

"""`cavshield verify` end to end: exit codes, report table, JSON, counterexample files, --replay."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from cavshield.cli import main

#: An even smaller grid than --quick, so that the CLI tests stay short on one core.
TINY_GRID = {"n_speed": 11, "n_gap": 20, "substeps": 5, "lc_n_speed": 3, "lc_n_gap": 3}


def _serial(counterexample_dir) -> list[str]:
    """The flags of a quiet single-process run that saves counterexamples under ``counterexample_dir``."""
    return ["--no-progress", "--workers", "1", "--counterexample-dir", str(counterexample_dir)]


def _config(tmp_path, **keys):
    path = tmp_path / "shield.json"
    keys.setdefault("grid", TINY_GRID)
    path.write_text(json.dumps(keys))
    return str(path)


def test_sound_configuration_passes_and_writes_json(tmp_path, capsys):
    """The default shield: exit 0, a table row per part, and a JSON report with ok = true."""
    report = tmp_path / "report.json"
    status = main(
        [
            "verify",
            "--config",
            _config(tmp_path),
            "--grid",
            "--properties",
            "3",
            "--json",
            str(report),
            *_serial(tmp_path / "cx"),
        ]
    )
    out = capsys.readouterr().out
    assert status == 0, out
    assert "verify: PASS" in out and "cases checked" in out
    data = json.loads(report.read_text())
    assert data["ok"] is True
    assert [p["part"] for p in data["parts"]] == ["grid", "properties"]
    assert all(p["violations"] == 0 for p in data["parts"])
    assert not (tmp_path / "cx").exists()


def test_planted_bug_fails_saves_and_replays(tmp_path, capsys):
    """ε removed: exit 1, the grid counterexample is saved, and --replay reproduces it (exit 1)."""
    cx = tmp_path / "cx"
    status = main(
        [
            "verify",
            "--config",
            _config(tmp_path, response_time=0.0, allow_unsound=True),
            "--grid",
            *_serial(cx),
        ]
    )
    out = capsys.readouterr().out
    assert status == 1 and "verify: FAIL" in out
    saved = cx / "grid.json"
    assert saved.is_file()
    assert main(["verify", "--replay", str(saved)]) == 1
    assert "REPRODUCED" in capsys.readouterr().out


def test_proofs_part_names_violated_side_condition(tmp_path, capsys, monkeypatch):
    """b_ego > b_other (allow_unsound): the proofs part fails, names the side condition and the failing lemma.

    Only lemma L4 (headway at every instant) and what it uses are run, to keep the test short.
    """
    import cavshield.proofs.runner

    original = cavshield.proofs.runner.run_proofs
    monkeypatch.setattr(
        cavshield.proofs.runner, "run_proofs", lambda params, **kw: original(params, **{**kw, "lemmas": ["L4"]})
    )
    status = main(
        [
            "verify",
            "--config",
            _config(tmp_path, brake_ego=8.0, allow_unsound=True),
            "--proofs",
            *_serial(tmp_path / "cx"),
        ]
    )
    out = capsys.readouterr().out
    assert status == 1
    assert "brake_ego (8.0) > brake_other (6.0)" in out
    assert "L4" in out


def test_unknown_key_exits_2_naming_it(tmp_path, capsys):
    """A configuration with an unknown key is bad input: exit 2 and the key is named."""
    status = main(
        ["verify", "--config", _config(tmp_path, min_headwy=3.0), "--grid", "--no-progress", "--workers", "1"]
    )
    assert status == 2
    assert "min_headwy" in capsys.readouterr().err


def test_bad_workers_exits_2(capsys):
    """--workers 0 is refused."""
    assert main(["verify", "--workers", "0", "--grid"]) == 2


def _verify_quick(tmp_path, config: str | None, *parts: str) -> tuple[subprocess.CompletedProcess, dict]:
    """Run ``cavshield verify --quick [--config CONFIG] PARTS...`` as a console command (the default
    configuration without ``config``); (process, JSON report)."""
    report = tmp_path / f"{os.path.basename(config) if config else 'default'}.report.json"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "cavshield.cli",
            "verify",
            "--quick",
            *(["--config", config] if config else []),
            *parts,
            "--json",
            str(report),
            *_serial(tmp_path / "cx"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    return result, json.loads(report.read_text())


def test_quick_preset_every_part_subprocess(tmp_path):
    """`cavshield verify --quick` with every part, at even smaller explicit sizes, as a console command (CI):
    the sound default passes every part, the proofs included (exit 0, ``ok`` true, no counterexample)."""
    result, data = _verify_quick(
        tmp_path, _config(tmp_path), "--proofs", "--grid", "--properties", "3", "--falsify", "8"
    )
    output = result.stdout + result.stderr
    parts = {p["part"]: p for p in data["parts"]}
    assert set(parts) == {"proofs", "grid", "properties", "falsify"}
    for name, part in parts.items():
        assert part["violations"] == 0 and part["error"] is None and part["ok"], (name, part, output)
    assert "part" in result.stdout and "cases checked" in result.stdout
    assert data["ok"] is True and result.returncode == 0, output
    assert "verify: PASS" in result.stdout
    assert not (tmp_path / "cx").exists()


def test_quick_preset_planted_bug_fails_naming_the_part(tmp_path):
    """`cavshield verify --quick` on a planted-bug configuration (ε removed from the safe distance while the
    simulation period stays 0.1 s, ``allow_unsound``): exit 1, ``ok`` false, and the grid part named as
    violated in the table, in the JSON report and by its saved counterexample."""
    config = _config(tmp_path, response_time=0.0, allow_unsound=True)
    result, data = _verify_quick(tmp_path, config, "--grid")
    output = result.stdout + result.stderr
    assert result.returncode == 1, output
    assert data["ok"] is False
    (grid,) = data["parts"]
    assert grid["part"] == "grid" and grid["violations"] > 0 and not grid["ok"], grid
    assert data["counterexample_files"] == {"grid": str(tmp_path / "cx" / "grid.json")}
    assert "grid: counterexample saved to" in result.stdout and "verify: FAIL" in result.stdout
    assert "planted-bug run" in result.stderr


@pytest.mark.slow
def test_quick_preset_subprocess(tmp_path):
    """`cavshield verify --quick` (full preset, every part) runs as a console command and writes its JSON."""
    result, data = _verify_quick(tmp_path, None)
    assert {p["part"] for p in data["parts"]} == {"proofs", "grid", "visibility", "properties", "falsify", "cut-in"}
    assert result.returncode == (0 if data["ok"] else 1), result.stdout + result.stderr

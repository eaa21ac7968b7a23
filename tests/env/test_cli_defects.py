"""`cavshield simulate`: warns about CAVs starting outside the invariant, counts those steps, refuses a
missing --json folder, writes files with the umask's mode, writes --video."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys


def run_cli(*args, umask=None):
    preexec = (lambda: os.umask(umask)) if umask is not None else None
    return subprocess.run(
        [sys.executable, "-m", "cavshield.cli", "simulate", "--no-progress", *args],
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=preexec,
    )


def test_dense_start_outside_the_invariant_is_warned_and_counted(tmp_path):
    """At ρ = 1.5 CAVs start outside the invariant: a warning, and the steps outside are counted (> 0)."""
    out = tmp_path / "dense.json"
    result = run_cli("--density", "1.5", "--steps", "20", "--json", str(out))
    assert result.returncode == 0, result.stderr
    assert "WARNING" in result.stdout and "outside the shield's invariant" in result.stdout
    assert json.loads(out.read_text())["outside_invariant_steps"] > 0
    row = [line for line in result.stdout.splitlines() if line.startswith("CAV steps outside the invariant")]
    assert row and int(row[0].split()[-1]) > 0


def test_default_density_starts_inside_the_invariant(tmp_path):
    """At the default density no warning is printed and no step is spent outside the invariant."""
    out = tmp_path / "m.json"
    result = run_cli("--steps", "10", "--json", str(out))
    assert result.returncode == 0, result.stderr
    assert "outside the shield's invariant" not in result.stdout
    assert json.loads(out.read_text())["outside_invariant_steps"] == 0


def test_json_into_a_missing_folder_is_an_error(tmp_path):
    """--json into a folder that does not exist exits 2 naming the flag and the folder, creating nothing."""
    target = tmp_path / "no" / "such" / "m.json"
    result = run_cli("--steps", "5", "--json", str(target))
    assert result.returncode == 2
    assert "--json" in result.stderr and str(tmp_path / "no" / "such") in result.stderr
    assert not (tmp_path / "no").exists()


def test_json_file_mode_follows_the_umask(tmp_path):
    """The JSON file gets 0666 & ~umask (0644 under umask 022, 0664 under 002), not mkstemp's 0600."""
    for umask, mode in ((0o022, 0o644), (0o002, 0o664)):
        out = tmp_path / f"m{umask:o}.json"
        result = run_cli("--steps", "3", "--json", str(out), umask=umask)
        assert result.returncode == 0, result.stderr
        assert stat.S_IMODE(out.stat().st_mode) == mode


def test_video_is_written(tmp_path):
    """--video PATH.gif writes one frame per control step plus the initial one."""
    import imageio.v3 as iio

    out = tmp_path / "clip.gif"
    result = run_cli("--steps", "6", "--n-vehicles", "9", "--video", str(out))
    assert result.returncode == 0, result.stderr
    assert iio.imread(out, index=None).shape[0] == 7
    bad = run_cli("--steps", "2", "--video", str(tmp_path / "clip.avi"))
    assert bad.returncode == 2 and "--video" in bad.stderr

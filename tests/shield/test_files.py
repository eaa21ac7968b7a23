"""Tests of cavshield.shield.files: atomic writes leave either the old or the complete new file, and no temp file."""

from __future__ import annotations

import json
import os

import pytest

from cavshield.shield.files import write_atomic, write_json_atomic, write_text_atomic


def test_json_round_trip_creates_folders(tmp_path):
    """A JSON report written into a missing folder reads back equal, with nothing else left in the folder."""
    path = tmp_path / "a" / "b" / "report.json"
    write_json_atomic(path, {"x": [1, 2.5], "ok": True})
    assert json.loads(path.read_text()) == {"x": [1, 2.5], "ok": True}
    assert os.listdir(path.parent) == ["report.json"]


def test_failed_write_keeps_the_old_file_and_no_temp(tmp_path):
    """A writer that raises half-way leaves the previous file intact and removes its temporary file."""
    path = tmp_path / "metrics.txt"
    write_text_atomic(path, "old\n")

    def broken(temporary: str) -> None:
        with open(temporary, "w") as handle:
            handle.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, broken)
    assert path.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["metrics.txt"]


def test_directory_target_is_a_clear_error(tmp_path):
    """Writing onto an existing directory raises ValueError naming it, and creates nothing."""
    with pytest.raises(ValueError, match="is a directory"):
        write_json_atomic(tmp_path, {"x": 1})
    assert os.listdir(tmp_path) == []


def test_strict_json_refuses_nan(tmp_path):
    """dump options reach json.dump: allow_nan=False rejects NaN before anything is written."""
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "r.json", {"x": float("nan")}, allow_nan=False)
    assert os.listdir(tmp_path) == []


def test_new_files_get_the_umask_mode_and_existing_files_keep_theirs(tmp_path):
    """A new file gets 0666 & ~umask (not mkstemp's 0600); a replaced file keeps its mode."""
    import os
    import stat

    from cavshield.shield.files import write_text_atomic

    old = os.umask(0o027)
    try:
        write_text_atomic(tmp_path / "new.txt", "x")
        assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o640
        (tmp_path / "kept.txt").write_text("y")
        os.chmod(tmp_path / "kept.txt", 0o604)
        write_text_atomic(tmp_path / "kept.txt", "z")
        assert stat.S_IMODE((tmp_path / "kept.txt").stat().st_mode) == 0o604
    finally:
        os.umask(old)


def test_require_parent_folder_names_the_flag_and_folder(tmp_path):
    """An output path in a missing folder is a ValueError naming the flag and the folder."""
    import pytest

    from cavshield.shield.files import require_parent_folder

    assert require_parent_folder(tmp_path / "a.json", "--json") == tmp_path / "a.json"
    with pytest.raises(ValueError, match=r"--json: folder .*missing.* does not exist"):
        require_parent_folder(tmp_path / "missing" / "a.json", "--json")


def test_require_output_folder_exits_naming_the_flag(tmp_path, capsys):
    """A command-line output in a missing folder ends the command (exit status 2) with the flag named; an
    existing folder, or no output asked for, passes."""
    import argparse

    from cavshield.shield.files import require_output_folder

    parser = argparse.ArgumentParser(prog="demo")
    require_output_folder(parser, None, "--json")
    require_output_folder(parser, tmp_path / "out.json", "--json")
    with pytest.raises(SystemExit) as exit_info:
        require_output_folder(parser, tmp_path / "missing" / "out.json", "--json")
    assert exit_info.value.code == 2
    assert "--json: folder" in capsys.readouterr().err

"""Corrupt checkpoints are reported by what is wrong with the file, never by the unpickler's internals."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from cavshield.planner.checkpoint import CHECKPOINT_FORMAT, CheckpointError, load_checkpoint, save_atomic


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"", "the file is empty"),
        (b"\x80\x02.", "not a torch zip archive"),  # torch's own message: "pop from empty list"
        (b".", "not a torch zip archive"),
    ],
)
def test_corrupt_checkpoint_message(tmp_path, content, reason):
    """The error names the file, the reason and the expected format, not "pop from empty list"."""
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as caught:
        load_checkpoint(path)
    message = str(caught.value)
    assert str(path) in message and reason in message and CHECKPOINT_FORMAT in message
    assert "pop from empty list" not in message


def test_truncated_checkpoint_message(tmp_path):
    """A checkpoint cut in half (a killed copy) is reported as not a complete archive."""
    path = tmp_path / "checkpoint.pt"
    save_atomic({"format": CHECKPOINT_FORMAT, "x": torch.ones(100)}, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt: not a torch zip archive"):
        load_checkpoint(path)


def test_evaluate_cli_reports_a_corrupt_run_directory(tmp_path):
    """`cavshield evaluate --policy RUN_DIR` with a corrupt checkpoint exits 2 with the reason."""
    (tmp_path / "checkpoint.pt").write_bytes(b"\x80\x02.")
    result = subprocess.run(
        [sys.executable, "-m", "cavshield.cli", "evaluate", "--policy", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2
    assert "not a torch zip archive" in result.stderr and "pop from empty list" not in result.stderr

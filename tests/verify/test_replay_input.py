"""`cavshield verify --replay FILE` on a file that is not a counterexample names the file and what it expected."""

from __future__ import annotations

import pytest

from cavshield.verify.replay import _load


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"\xff\xfe\x00binary", "not a text file"),
        (b"not json", "not valid JSON"),
        (b"[1, 2]", "holds a JSON list"),
    ],
)
def test_replay_of_a_non_counterexample_file(tmp_path, content, reason):
    """Binary, non-JSON and non-object files raise ValueError naming the flag, the file and the format."""
    path = tmp_path / "case.json"
    path.write_bytes(content)
    with pytest.raises(ValueError) as caught:
        _load(str(path))
    message = str(caught.value)
    assert message.startswith("--replay:") and str(path) in message and reason in message
    assert "expected a UTF-8 JSON counterexample" in message
    assert "codec" not in message

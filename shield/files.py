"""Atomic file writes shared by every package (standard library only).

A file that matters (a report, a metrics JSON, a checkpoint) is written to a temporary file in the same
folder, flushed to disk, then moved over the destination with ``os.replace``: a reader sees either the
old file or the complete new one, never a torn write, and a failed write leaves no temporary file behind.
It lives in ``shield/`` because ``shield`` is the one package every other package may import.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, Union

PathLike = Union[str, "os.PathLike[str]"]


def write_atomic(path: PathLike, write: Callable[[str], object]) -> None:
    """Call ``write(temporary_path)`` (its return value is ignored), fsync the result, then ``os.replace`` it
    onto ``path``.

    Raises:
        ValueError: ``path`` is an existing directory.
        OSError: the folder cannot be created or written (the temporary file is removed first).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"output path {path} is a directory, not a file")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(temporary)
        with open(temporary, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def write_text_atomic(path: PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_atomic(path, lambda temporary: Path(temporary).write_text(text, encoding="utf-8"))


def write_json_atomic(path: PathLike, data: Any, **dump_options: Any) -> None:
    """Write ``data`` as indented JSON (plus a final newline) to ``path`` atomically.

    ``dump_options`` go to :func:`json.dump` (``indent`` defaults to 2).
    """
    dump_options.setdefault("indent", 2)
    write_text_atomic(path, json.dumps(data, **dump_options) + "\n")

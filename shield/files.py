"""Atomic file writes shared by every package (standard library only).

A file that matters (a report, a metrics JSON, a checkpoint) is written to a temporary file in the same
folder, flushed to disk, then moved over the destination with ``os.replace``: a reader sees either the
old file or the complete new one, never a torn write, and a failed write leaves no temporary file behind.
It lives in ``shield/`` because ``shield`` is the one package every other package may import.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, Union

PathLike = Union[str, "os.PathLike[str]"]


def _umask() -> int:
    """The process's file-mode creation mask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def require_parent_folder(path: PathLike, flag: str) -> Path:
    """``path`` as a ``Path`` if its folder exists, else ``ValueError`` naming ``flag`` and the folder.

    Command-line outputs (``--json``, ``--video``) are written only into folders that exist: a typo in a
    folder name is an error, not a new folder tree.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise ValueError(f"{flag}: folder {str(path.parent)!r} does not exist (create it first)")
    return path


def require_output_folder(parser: argparse.ArgumentParser, path: PathLike | None, flag: str) -> None:
    """:func:`require_parent_folder` for a command-line output: ``parser.error`` (exit status 2, naming
    ``flag``) where the folder of ``path`` does not exist, so that the command fails before its work, not
    after it; nothing to check when ``path`` is None or empty (the output was not asked for)."""
    if not path:
        return
    try:
        require_parent_folder(path, flag)
    except ValueError as error:
        parser.error(str(error))


def write_atomic(path: PathLike, write: Callable[[str], object]) -> None:
    """Call ``write(temporary_path)`` (its return value is ignored), fsync the result, then ``os.replace`` it
    onto ``path``.

    The file gets the mode a plain ``open(path, "w")`` would give it: an existing file's mode, else
    ``0o666`` less the umask. Missing parent folders are created (run directories); command-line outputs
    check theirs first with :func:`require_parent_folder`.

    Raises:
        ValueError: ``path`` is an existing directory.
        OSError: the folder cannot be created or written (the temporary file is removed first).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"output path {path} is a directory, not a file")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    # mkstemp creates mode 0600; give the file the mode open() would: the old file's, else 0666 minus umask.
    os.fchmod(fd, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~_umask())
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

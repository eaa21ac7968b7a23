"""Atomic checkpoint files, loaded with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts (nothing that needs pickle's
arbitrary-object path), written to a temporary file beside ``path`` and moved over it with ``os.replace``, so
a run killed mid-write leaves the previous checkpoint intact. numpy arrays are converted to tensors on
save (``weights_only=True`` refuses numpy objects) and back on load by :func:`to_numpy_tree`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cavshield.shield.files import write_atomic

#: Format tag stored in every checkpoint; bumped when the layout changes incompatibly.
CHECKPOINT_FORMAT = "cavshield-planner-v1"


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or does not match the configuration it is loaded into."""


def to_tensor_tree(tree: Any) -> Any:
    """Replace every numpy array in a nested dict / list by a torch tensor (for ``weights_only`` files)."""
    import torch

    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree if tree.flags.c_contiguous else np.array(tree, order="C"))
    if isinstance(tree, dict):
        return {key: to_tensor_tree(value) for key, value in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(to_tensor_tree(value) for value in tree)
    if isinstance(tree, np.generic):
        return tree.item()
    return tree


def to_numpy_tree(tree: Any) -> Any:
    """Inverse of :func:`to_tensor_tree` (every tensor becomes a numpy array)."""
    import torch

    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    if isinstance(tree, dict):
        return {key: to_numpy_tree(value) for key, value in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(to_numpy_tree(value) for value in tree)
    return tree


def save_atomic(obj: dict, path: str | Path) -> None:
    """``torch.save`` to ``path`` atomically (:func:`cavshield.shield.files.write_atomic`: temp file, fsync, ``os.replace``)."""
    import torch

    write_atomic(path, lambda temporary: torch.save(obj, temporary))


def _unreadable_reason(path: Path, error: Exception) -> str:
    """What is wrong with a file ``torch.load`` refused, in words (not the unpickler's internal message)."""
    import pickle
    import zipfile

    if path.stat().st_size == 0:
        return "the file is empty"
    if not zipfile.is_zipfile(path):
        return "not a torch zip archive (truncated, overwritten or another format)"
    if isinstance(error, pickle.UnpicklingError):
        return "it holds objects other than tensors and plain data (refused by weights_only=True)"
    return f"the archive is damaged ({type(error).__name__})"


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint dict with ``weights_only=True``; raise :class:`CheckpointError` with the reason."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for truncated / foreign files
        raise CheckpointError(
            f"checkpoint {path} is corrupt: {_unreadable_reason(path, error)} (expected a {CHECKPOINT_FORMAT} "
            "file written by `cavshield train`; re-train or point at another run)"
        ) from error
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a {CHECKPOINT_FORMAT} checkpoint")
    return obj

"""Atomic checkpoint files, loaded with ``torch.load(weights_only=True)``, and the files of a training run.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts (nothing that needs pickle's
arbitrary-object path), written to a temporary file beside ``path`` and moved over it with ``os.replace``, so
a run killed mid-write leaves the previous checkpoint intact. numpy arrays are converted to tensors on
save (``weights_only=True`` refuses numpy objects) and back on load by :func:`to_numpy_tree`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.shield.files import write_atomic

#: Format tag stored in every checkpoint; bumped when the layout changes incompatibly.
CHECKPOINT_FORMAT = "cavshield-planner-v1"
#: A run's training checkpoint: learner, counters and random-generator states (an exact ``--resume``).
CHECKPOINT_FILE = "checkpoint.pt"
#: The best validated policy of a run (``eval_every``); ``cavshield evaluate --policy DIR`` prefers it.
BEST_POLICY_FILE = "best_policy.pt"
#: The replay buffer stored with each checkpoint (``save_buffer``).
BUFFER_FILE = "buffer.pt"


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


#: Fields that must agree between a checkpoint and the run that resumes it.
RESUME_FIXED_FIELDS = (
    "algo",
    "seed",
    "cav_ratio",
    "density",
    "n_vehicles",
    "n_lanes",
    "decision_period",
    "reward_weight",
    "reward_mix",
    "collision_penalty",
    "terminate_on_collision",
    "episodes",
    "steps",
    "num_envs",
    "buffer_size",
    "hidden_size",
    "batch_size",
    "sequence_length",
    "burn_in",
    "critic_action",
    "critic_head",
    "actor_update",
    "actor_entropy",
    "reward_centering",
    "change_margin",
    "reward_politeness",
    "politeness_range",
    "time_feature",
    "n_step",
    "incentive_features",
    "explore_guide",
    "target_action",
    "policy_prior",
    "prior_warmup",
    "prior_threshold",
    "prior_gain_threshold",
    "prior_bonus",
    "eval_episodes",
    "eval_seed",
    "selection",
    "selection_weight",
    "selection_reference",
    "selection_margin",
    "shield_config_values",
    "learning_rate",
    "gamma",
    "tau",
    "target_update_frequency",
)


def checkpoint_payload(args: Any, learner: Any, counters: dict, rng: np.random.Generator) -> dict:
    """Everything an exact resume needs except the replay buffer (stored next to it)."""
    import torch

    return {
        "format": CHECKPOINT_FORMAT,
        "kind": "train",
        "args": dataclasses.asdict(args),
        "obs_size": args.obs_size,
        "n_agents": args.n_agents,
        "hidden_size": args.hidden_size,
        "learner": learner.state_dict(),
        "counters": dict(counters),
        "numpy_rng": json.dumps(rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(),
    }


def save_checkpoint(run_dir: Path, args: Any, learner: Any, buffer, counters: dict, rng: np.random.Generator) -> None:
    """Write ``buffer.pt`` then ``checkpoint.pt`` atomically; both carry the step they belong to."""
    if args.save_buffer:
        save_atomic(
            {
                "format": CHECKPOINT_FORMAT,
                "kind": "buffer",
                "global_step": counters["global_step"],
                "buffer": to_tensor_tree(buffer.state_dict()),
            },
            run_dir / BUFFER_FILE,
        )
    save_atomic(checkpoint_payload(args, learner, counters, rng), run_dir / CHECKPOINT_FILE)


def check_resume_compatible(saved: dict, args: Any) -> None:
    """Raise ``CheckpointError`` naming the first field on which a resumed run would differ."""
    for name in RESUME_FIXED_FIELDS:
        if saved.get(name) != getattr(args, name):
            raise CheckpointError(
                f"cannot resume: the checkpoint has {name}={saved.get(name)!r}, this run has "
                f"Args.{name}={getattr(args, name)!r}"
            )


def load_training_state(run_dir: Path, args: Any, learner: Any, buffer: Any, rng: np.random.Generator) -> dict:
    """Restore what :func:`save_checkpoint` wrote into ``learner``, ``buffer`` (with ``args.save_buffer``),
    ``rng`` and torch's global generator; return the run's counters. Raise :class:`CheckpointError` if the
    checkpoint does not belong to ``args`` (:data:`RESUME_FIXED_FIELDS`) or to this environment."""
    import torch

    saved = load_checkpoint(run_dir / CHECKPOINT_FILE)
    check_resume_compatible(saved["args"], args)
    if saved["obs_size"] != args.obs_size or saved["n_agents"] != args.n_agents:
        raise CheckpointError(
            f"cannot resume: checkpoint has obs_size={saved['obs_size']}, "
            f"n_agents={saved['n_agents']}, the environment {args.obs_size}, {args.n_agents}"
        )
    learner.load_state_dict(saved["learner"])
    counters = dict(saved["counters"])
    rng.bit_generator.state = json.loads(saved["numpy_rng"])
    torch.set_rng_state(saved["torch_rng"])
    if args.save_buffer:
        stored = load_checkpoint(run_dir / BUFFER_FILE)
        if stored["global_step"] != counters["global_step"]:
            raise CheckpointError("cannot resume: buffer.pt and checkpoint.pt belong to different steps")
        buffer.load_state_dict(to_numpy_tree(stored["buffer"]))
    return counters

"""ε-greedy proposals of the shared recurrent actor, with a linearly decaying ε and a guided exploration.

With probability ε (per CAV) a proposal is exploratory: with probability ``guide_fraction`` the guide's
action (the policy prior's rule, ``cavshield.planner.prior``), else uniform over A = {KL, CL, CR}. Every
proposal, exploratory or greedy, is mapped through Φ by a shielded environment before it is executed.
"""

from __future__ import annotations

import numpy as np


def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    """ε decaying linearly from ``start_e`` to ``end_e`` over ``duration`` steps, then constant.

    >>> linear_schedule(1.0, 0.0, 10, 5)
    0.5
    """
    slope = (end_e - start_e) / max(1, duration)
    return max(slope * t + start_e, end_e)


def select_actions(
    actor,
    obs_features,
    prev_action,
    start,
    state,
    epsilon: float,
    rng: np.random.Generator,
    guide: np.ndarray | None = None,
    guide_fraction: float = 0.0,
    logit_bias: np.ndarray | None = None,
):
    """ε-greedy proposals ``(E, C)`` int64 and the actor's next recurrent state.

    The greedy action is ``argmax π(o^i)`` of the shared actor after its state was reset where
    ``start``; with probability ε (independently per CAV) an exploratory action replaces it: with
    probability ``guide_fraction`` the ``guide`` action ``(E, C)`` (``Args.explore_guide``), else a uniform
    one of A. All kinds are *proposals*: the shielded environment maps every one through Φ before
    executing it. ``logit_bias`` ``(E, C, 3)`` is added to the logits before the argmax (``Args.prior_bonus``).
    """
    import torch

    with torch.inference_mode():
        logits, state = actor(
            torch.from_numpy(obs_features)[None],
            torch.from_numpy(prev_action)[None],
            torch.from_numpy(start)[None],
            state,
        )
    logits = logits[0] if logit_bias is None else logits[0] + torch.from_numpy(logit_bias)
    greedy = logits.argmax(-1).numpy().astype(np.int64)
    random_action = rng.integers(0, 3, size=greedy.shape)
    explore = rng.random(greedy.shape) < epsilon
    if guide is not None and guide_fraction > 0:
        random_action = np.where(rng.random(greedy.shape) < guide_fraction, guide, random_action)
    return np.where(explore, random_action, greedy), state

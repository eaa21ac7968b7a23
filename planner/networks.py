"""Recurrent actor and centralised recurrent critic of the safe actor-critic (Han et al., AAAI-23, Fig. 3).

Shapes (time-major, as ``torch.nn.LSTM`` without ``batch_first``):
    ``T`` time steps (decision periods), ``B`` environments, ``C`` CAV slots, ``F`` observation features.

Actor π(o^i) — decentralised, one set of weights shared by every CAV (parameter sharing, so ``C`` may
vary between scenarios, 0..30):

    x_t = ReLU(FC([o^i_t, onehot(a^i_{t-1})]))            # action–observation history input
    h_t = LSTMCell(x_t, (1 - start_t) * h_{t-1})           # state reset at episode starts
    logits_t = FC(h_t)  over A = {KL, CL, CR}

Critic Q(o, a) — centralised (training time only): agent i's own observation plus a permutation-invariant
masked mean over the *other* CAVs of the same environment (their observations enter the LSTM, their
actions enter the head), so it sees more than one agent's information and works for any number of CAVs:

    e^j_t = ReLU(FC_e(o^j_t))
    p^i_t = mean_{j != i, mask_j} ReLU(FC_p(e^j_t))                      # others' observations
    z_t   = LSTMCell(ReLU(FC_in([e^i_t, p^i_t])), (1 - start_t) * z_{t-1})
    q^i_t = mean_{j != i, mask_j} ReLU(FC_q([e^j_t, u^j_t]))             # others' actions
    Q^i_t = FC(ReLU(FC([z_t, u^i_t, q^i_t])))

``u`` is a 4-way action code (KL, CL, CR, ES) as a one-hot or a relaxed (Gumbel-softmax) vector; the actor
never proposes ES but Φ may execute it, so the critic can score executed actions. The recurrent state
of the critic depends only on observations, so the target ``Q'(o', π'(o'))`` and the actor's gradient
``∇_{a^i} Q`` use the same hidden state as the critic's Bellman loss.

Activation ReLU and hidden size 128 in FC and LSTM layers are the paper's Table "Safe Actor-Critic
Hyperparameters".
"""

from __future__ import annotations

import torch
from torch import nn

#: Number of actions the actor proposes: A = {KL, CL, CR}.
NUM_PROPOSABLE = 3
#: Number of executable action codes (KL, CL, CR, ES) the critic scores.
NUM_EXECUTABLE = 4


def mask_hidden(h: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """Reset recurrent state where a new episode starts: ``(1.0 - start) * h``.

    Args:
        h: hidden or cell state ``(..., H)``.
        start: ``(...)`` bool or float, 1 where the step is the first of an episode.

    Returns:
        ``(..., H)`` state with the started entries zeroed.
    """
    return (1.0 - start.to(h.dtype)).unsqueeze(-1) * h


def masked_mean_of_others(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the *other* valid agents of the same environment, for every agent.

    ``out[..., i, :] = sum_{j != i, mask_j} values[..., j, :] / max(1, #{j != i: mask_j})``; 0 where
    agent i has no valid peer. O(C) via the sum-minus-self identity.

    Args:
        values: ``(..., C, H)``.
        mask: ``(..., C)`` bool, valid agents.

    Returns:
        ``(..., C, H)``.
    """
    m = mask.to(values.dtype).unsqueeze(-1)
    masked = values * m
    total = masked.sum(dim=-2, keepdim=True)
    count = m.sum(dim=-2, keepdim=True) - m  # others only
    return (total - masked) / count.clamp(min=1.0)


def unroll_lstm(
    cell: nn.LSTMCell, x: torch.Tensor, start: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]
) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """Run ``cell`` over ``x`` ``(T, B, C, H)``, resetting ``(h, c)`` (each ``(B, C, H)``) before every step
    t where ``start[t]`` ``(B,)`` is true; returns the hidden states ``(T, B, C, H)`` and the final ``(h, c)``."""
    steps, batch, agents, size = x.shape
    h, c = state
    outputs = []
    resets = start.reshape(steps, -1).any(-1).tolist() if steps else []  # one host sync for the whole window
    for t in range(steps):
        if resets[t]:  # (1 - 0) * h is h bit for bit: a step without a reset skips the two masks
            reset = start[t].unsqueeze(-1).expand(batch, agents)
            h, c = mask_hidden(h, reset), mask_hidden(c, reset)
        h_flat, c_flat = cell(
            x[t].reshape(batch * agents, size), (h.reshape(batch * agents, size), c.reshape(batch * agents, size))
        )
        h, c = h_flat.reshape(batch, agents, size), c_flat.reshape(batch, agents, size)
        outputs.append(h)
    hidden = torch.stack(outputs) if outputs else x.new_zeros(0, batch, agents, size)
    return hidden, (h, c)


class RecurrentActor(nn.Module):
    """Decentralised recurrent policy π(o^i) over the action–observation history (shared by all CAVs)."""

    def __init__(self, obs_size: int, hidden_size: int = 128) -> None:
        super().__init__()
        if obs_size <= 0:
            raise ValueError(f"RecurrentActor.obs_size must be > 0, got {obs_size}")
        if hidden_size <= 0:
            raise ValueError(f"RecurrentActor.hidden_size must be > 0, got {hidden_size}")
        self.obs_size = obs_size
        self.hidden_size = hidden_size
        self.fc = nn.Linear(obs_size + NUM_EXECUTABLE, hidden_size)
        self.lstm = nn.LSTMCell(hidden_size, hidden_size)
        self.head = nn.Linear(hidden_size, NUM_PROPOSABLE)

    def initial_state(self, batch: int, agents: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Zero ``(h, c)``, each ``(B, C, H)``."""
        zeros = torch.zeros(batch, agents, self.hidden_size)
        return zeros, zeros.clone()

    def forward(
        self,
        features: torch.Tensor,
        prev_action: torch.Tensor,
        start: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Logits for a sequence.

        Args:
            features: ``(T, B, C, F)`` float observations.
            prev_action: ``(T, B, C)`` int64 executed action of the previous step (0..3), -1 for none.
            start: ``(T, B)`` bool, step t is the first of an episode (state reset before it).
            state: ``(h, c)`` each ``(B, C, H)``; zeros if None.

        Returns:
            logits ``(T, B, C, 3)`` and the final ``(h, c)``.
        """
        _, batch, agents, obs_size = features.shape
        if obs_size != self.obs_size:
            raise ValueError(f"features has {obs_size} features per agent, the actor expects {self.obs_size}")
        h, c = self.initial_state(batch, agents) if state is None else state
        prev = one_hot_or_zero(prev_action, NUM_EXECUTABLE, features.dtype)
        x = torch.relu(self.fc(torch.cat([features, prev], dim=-1)))
        hidden, (h, c) = unroll_lstm(self.lstm, x, start, (h, c))
        return self.head(hidden), (h, c)


class CentralisedCritic(nn.Module):
    """Centralised recurrent critic Q^i(o, a) with masked mean pooling over the other CAVs."""

    def __init__(self, obs_size: int, hidden_size: int = 128, per_action_head: bool = False) -> None:
        """``per_action_head``: the head outputs one value per executable action and Q is their dot
        product with the action vector (DQN / COMA style, ``Q = <Q(o, ·), u>``) instead of taking ``u``
        as one more input of the first head layer."""
        super().__init__()
        if obs_size <= 0:
            raise ValueError(f"CentralisedCritic.obs_size must be > 0, got {obs_size}")
        if hidden_size <= 0:
            raise ValueError(f"CentralisedCritic.hidden_size must be > 0, got {hidden_size}")
        self.obs_size = obs_size
        self.hidden_size = hidden_size
        self.encode = nn.Linear(obs_size, hidden_size)
        self.pool_obs = nn.Linear(hidden_size, hidden_size)
        self.fc_in = nn.Linear(2 * hidden_size, hidden_size)
        self.lstm = nn.LSTMCell(hidden_size, hidden_size)
        self.pool_act = nn.Linear(hidden_size + NUM_EXECUTABLE, hidden_size)
        self.per_action_head = bool(per_action_head)
        if self.per_action_head:
            self.fc_head = nn.Linear(2 * hidden_size, hidden_size)
            self.out = nn.Linear(hidden_size, NUM_EXECUTABLE)
        else:
            self.fc_head = nn.Linear(2 * hidden_size + NUM_EXECUTABLE, hidden_size)
            self.out = nn.Linear(hidden_size, 1)

    def initial_state(self, batch: int, agents: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Zero ``(h, c)``, each ``(B, C, H)``."""
        zeros = torch.zeros(batch, agents, self.hidden_size)
        return zeros, zeros.clone()

    def recurrent(
        self,
        features: torch.Tensor,
        mask: torch.Tensor,
        start: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Run the observation LSTM.

        Args:
            features: ``(T, B, C, F)``; mask: ``(T, B, C)`` bool; start: ``(T, B)`` bool.
            state: initial ``(h, c)`` each ``(B, C, H)``; zeros if None.

        Returns:
            hidden ``(T, B, C, H)``, per-agent embeddings ``(T, B, C, H)`` (for the action pooling) and
            the final ``(h, c)``.
        """
        _, batch, agents, obs_size = features.shape
        if obs_size != self.obs_size:
            raise ValueError(f"features has {obs_size} features per agent, the critic expects {self.obs_size}")
        embed = torch.relu(self.encode(features))
        pooled = masked_mean_of_others(torch.relu(self.pool_obs(embed)), mask)
        x = torch.relu(self.fc_in(torch.cat([embed, pooled], dim=-1)))
        h, c = self.initial_state(batch, agents) if state is None else state
        hidden, (h, c) = unroll_lstm(self.lstm, x, start, (h, c))
        return hidden, embed, (h, c)

    def head(
        self,
        hidden: torch.Tensor,
        embed: torch.Tensor,
        own_action: torch.Tensor,
        others_action: torch.Tensor,
        mask: torch.Tensor,
    ) -> torch.Tensor:
        """Q-values from the recurrent state and the actions.

        Args:
            hidden, embed: ``(..., C, H)`` from :meth:`recurrent`.
            own_action: ``(..., C, 4)`` action vector of agent i (one-hot or relaxed) — the one Q scores.
            others_action: ``(..., C, 4)`` action vectors pooled as the *other* agents' actions.
            mask: ``(..., C)`` bool valid agents.

        Returns:
            ``(..., C)`` Q-values.
        """
        if self.per_action_head:
            return (self.action_head(hidden, embed, others_action, mask) * own_action).sum(-1)
        others = masked_mean_of_others(torch.relu(self.pool_act(torch.cat([embed, others_action], -1))), mask)
        z = torch.relu(self.fc_head(torch.cat([hidden, own_action, others], dim=-1)))
        return self.out(z).squeeze(-1)

    def action_head(
        self, hidden: torch.Tensor, embed: torch.Tensor, others_action: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """``Q(o, ·)`` ``(..., C, 4)`` of the ``per_action_head`` critic: one value per executable action of agent
        i, the others' actions fixed (:meth:`head` is its dot product with the own action vector)."""
        if not self.per_action_head:
            raise ValueError("CentralisedCritic.action_head needs per_action_head=True")
        others = masked_mean_of_others(torch.relu(self.pool_act(torch.cat([embed, others_action], -1))), mask)
        z = torch.relu(self.fc_head(torch.cat([hidden, others], dim=-1)))
        return self.out(z)

    def forward(self, features, mask, start, action, state=None) -> torch.Tensor:
        """``Q^i(o, a)`` ``(T, B, C)`` for one action vector ``(T, B, C, 4)`` used as own and others' actions."""
        hidden, embed, _ = self.recurrent(features, mask, start, state)
        return self.head(hidden, embed, action, action, mask)


def one_hot_or_zero(codes: torch.Tensor, num_classes: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """One-hot of int codes; a negative code (no action, e.g. before an episode's first step) gives zeros.

    >>> one_hot_or_zero(torch.tensor([2, -1]), 4).tolist()
    [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    """
    codes = codes.long()
    valid = codes >= 0
    out = torch.nn.functional.one_hot(codes.clamp(min=0), num_classes).to(dtype)
    return out * valid.unsqueeze(-1).to(dtype)


def pad_proposal(vector: torch.Tensor) -> torch.Tensor:
    """Extend a 3-way (KL, CL, CR) action vector with a zero ES entry: ``(..., 3) -> (..., 4)``."""
    return torch.cat([vector, vector.new_zeros(*vector.shape[:-1], NUM_EXECUTABLE - NUM_PROPOSABLE)], -1)

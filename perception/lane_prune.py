"""Structured ADMM pruning of the lane net (the machinery of :mod:`cavshield.perception.prune`).

The same problem as for the detector — ``min F(W)`` s.t. every pruned channel group keeps at most
``k_i`` non-zero output channels — solved with the same ADMM splitting (``W ← SGD on F + ρ/2‖W − Z +
U‖²``, ``Z ← Π(W + U)``, ``U ← U + W − Z``, ρ growing), hard projection, physical removal (by hand,
:func:`remove_lane_channels`) and fine-tuning.

Channel groups of :class:`~cavshield.perception.lanes.LaneNet` (a group's layers share their output
channel indices; a channel's parameters are the filter plus the BatchNorm scale and shift, or the
Linear's bias, so that a zeroed channel outputs exactly 0 after BN + ReLU):

=================  =====================================================================
``stem``           the stride-2 stem conv
``layerK.mid``     the first 3×3 conv of residual block K (its output feeds only conv2)
``layerK.out``     the block's second 3×3 conv *and* its 1×1 shortcut (added together)
``hidden``         the first Linear of the classification MLP (its units are the second
                   Linear's inputs)
=================  =====================================================================

The target is latency-aware: measured per layer on one thread (``perception/README.md``), the 3×3
convs of the stem and the blocks carry about 70 % of the unfolded net's time and the MLP's second
Linear (256 → 101·28·4, 11.6 MB of weights read every frame) about 20 %, so the conv groups keep
``conv_keep_ratio`` of their channels and the hidden layer ``hidden_keep_ratio`` of its units (the
second Linear's cost is proportional to it). Not pruned: the 1×1 conv to 8 channels and the first
Linear (together < 4 % of the time), the output Linear (its outputs are the logits) and the
training-only auxiliary branch (its input channels shrink with the features it reads).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from cavshield.perception.data import Frame
from cavshield.perception.lanes import LaneConfig, LaneDetector, LaneNet
from cavshield.perception.prune import ADMM, ADMMSchedule, group_params, hard_prune_groups, n_keep, run_admm_epochs
from cavshield.perception.train import LaneBatcher, TrainConfig, flush_denormal_weights, run_epochs


@dataclasses.dataclass(frozen=True)
class LanePruneConfig(ADMMSchedule):
    """The lane net's pruning: :class:`cavshield.perception.prune.ADMMSchedule` and the kept fractions."""

    admm_epochs: int = 2
    """Epochs of ADMM training on the unpruned net."""
    conv_keep_ratio: float = 0.5
    """Fraction of output channels kept in the stem and in every block's mid and output group."""
    hidden_keep_ratio: float = 0.25
    """Fraction of the classification MLP's hidden units kept."""
    batch_size: int = 16
    """Images per step."""

    def __post_init__(self) -> None:
        for name in ("conv_keep_ratio", "hidden_keep_ratio"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"LanePruneConfig.{name} must be in (0, 1], got {getattr(self, name)}")
        self.check_schedule()
        if self.batch_size < 1:
            raise ValueError("LanePruneConfig.batch_size must be >= 1")


def lane_channel_groups(model: LaneNet) -> list[tuple[str, list[tuple[nn.Module, nn.Module | None]]]]:
    """``(name, [(layer, its BatchNorm or None), ...])`` of every pruned channel group (module docstring)."""
    groups = [("stem", [(model.stem[0], model.stem[1])])]
    for k, block in enumerate((model.layer1, model.layer2, model.layer3), start=1):
        groups.append((f"layer{k}.mid", [(block.conv1, block.bn1)]))
        if block.short is not None:  # an identity shortcut ties the output to the input channels
            groups.append((f"layer{k}.out", [(block.conv2, block.bn2), (block.short[0], block.short[1])]))
    groups.append(("hidden", [(model.cls[0], None)]))
    return groups


def lane_keep_ratios(names: Sequence[str], config: LanePruneConfig) -> list[float]:
    """Keep ratio of each group: ``hidden_keep_ratio`` for the MLP, ``conv_keep_ratio`` otherwise."""
    return [config.hidden_keep_ratio if n == "hidden" else config.conv_keep_ratio for n in names]


def pruned_lane_config(config: LaneConfig, prune: LanePruneConfig) -> LaneConfig:
    """The architecture that :func:`prune_lanes` leaves: every group keeps ``n_keep`` of its channels.

    >>> c = pruned_lane_config(LaneConfig(), LanePruneConfig())
    >>> c.channels, c.mid_channels, c.hidden
    ((8, 16, 32, 64), (16, 32, 64), 64)
    """
    conv, hidden = prune.conv_keep_ratio, prune.hidden_keep_ratio
    return dataclasses.replace(
        config,
        channels=tuple(n_keep(c, conv) for c in config.channels),
        mid_channels=tuple(n_keep(c, conv) for c in config.block_mid_channels),
        hidden=n_keep(config.hidden, hidden),
    )


def lane_widths(model: LaneNet) -> dict:
    """Channels ``(stem, block 1, 2, 3 outputs)``, block mid widths and hidden units of a lane net."""
    blocks = (model.layer1, model.layer2, model.layer3)
    return {
        "channels": [model.stem[0].out_channels] + [b.conv2.out_channels for b in blocks],
        "mid_channels": [b.conv1.out_channels for b in blocks],
        "hidden": model.cls[0].out_features,
    }


def remove_lane_channels(model: LaneNet, groups, drops: Sequence[list[int]]) -> LaneNet:
    """A new, smaller :class:`LaneNet` without the channels ``drops`` of each group (``groups`` as
    :func:`lane_channel_groups`): every tensor of the state dict is sliced along its output axis by its
    own group and along its input axis by the group that produces its input (the aux branch's input
    is the concatenation of the three blocks' outputs). Written out by hand, as the net is small and
    fixed: removal is exact, so a hard-projected net gives the same logits."""
    cfg = model.config
    kept = {}
    for (name, group), drop in zip(groups, drops):
        n = group_params(group).shape[0]
        kept[name] = torch.tensor(sorted(set(range(n)) - set(drop)), dtype=torch.long)
    c = cfg.channels
    full = {"stem": c[0], "layer1.out": c[1], "layer2.out": c[2], "layer3.out": c[3]}
    for k, m in enumerate(cfg.block_mid_channels, start=1):
        full[f"layer{k}.mid"] = m
    full["hidden"] = cfg.hidden

    def idx(name: str) -> torch.Tensor:
        return kept.get(name, torch.arange(full[name]))

    out_of, in_of = {"stem.0": "stem", "stem.1": "stem", "cls.0": "hidden"}, {"cls.2": "hidden"}
    source = "stem"
    for k in (1, 2, 3):
        b = f"layer{k}"
        out_of.update({f"{b}.conv1": f"{b}.mid", f"{b}.bn1": f"{b}.mid", f"{b}.conv2": f"{b}.out"})
        out_of.update({f"{b}.bn2": f"{b}.out", f"{b}.short.0": f"{b}.out", f"{b}.short.1": f"{b}.out"})
        in_of.update({f"{b}.conv1": source, f"{b}.short.0": source, f"{b}.conv2": f"{b}.mid"})
        source = f"{b}.out"
    in_of["pool"] = "layer3.out"
    offsets = np.cumsum([0, c[1], c[2]])
    aux_in = torch.cat([idx(f"layer{k}.out") + int(offsets[k - 1]) for k in (1, 2, 3)])
    w = {n: len(idx(n)) for n in full}
    new_config = dataclasses.replace(
        cfg,
        channels=(w["stem"], w["layer1.out"], w["layer2.out"], w["layer3.out"]),
        mid_channels=(w["layer1.mid"], w["layer2.mid"], w["layer3.mid"]),
        hidden=w["hidden"],
    )
    state = {}
    for key, t in model.state_dict().items():
        module = key.rsplit(".", 1)[0]
        if module in out_of and t.dim() >= 1:
            t = t.index_select(0, idx(out_of[module]))
        if t.dim() >= 2:
            if module in in_of:
                t = t.index_select(1, idx(in_of[module]))
            elif module == "aux.0":
                t = t.index_select(1, aux_in)
        state[key] = t.clone()
    smaller = LaneNet(new_config)
    smaller.load_state_dict(state)
    smaller.train(model.training)
    return smaller


def prune_lanes(
    lanes: LaneDetector, frames: Sequence[Frame], config: LanePruneConfig = LanePruneConfig(), progress: bool = False
) -> tuple[LaneDetector, dict]:
    """ADMM → hard projection → physical removal → fine-tuning of a lane net (module docstring).

    Returns the pruned lane detector (a new object; ``lanes`` is untouched) and a report with the
    ADMM loss history, the final primal residual, the widths before and after and the fine-tune history.
    """
    if not frames or frames[0].image is None:
        raise ValueError("prune_lanes needs frames with camera images")
    torch.manual_seed(config.seed)
    model = copy.deepcopy(lanes.model)
    batcher = LaneBatcher(frames, lanes.config)
    report: dict = {"widths_before": lane_widths(model)}
    groups = lane_channel_groups(model)
    ratios = lane_keep_ratios([n for n, _ in groups], config)

    def train(epochs: int, seed: int) -> TrainConfig:
        return TrainConfig(epochs=epochs, batch_size=config.batch_size, lr=config.lr, seed=seed, threads=config.threads)

    def loss(idx: np.ndarray) -> torch.Tensor:  # reads ``model`` when called: the pruned net after removal
        return batcher.loss(model, idx)

    if config.admm_epochs > 0:
        admm = ADMM(model, ratios, config.rho, groups=[g for _, g in groups])
        phase = train(config.admm_epochs, config.seed)
        history, residual = run_admm_epochs(model, admm, len(frames), loss, phase, config, progress, "lanes admm")
        report["admm_history"], report["admm_primal_residual"] = history, residual
    model.zero_grad(set_to_none=True)  # the last step's gradients have the unpruned shapes
    drops = hard_prune_groups([g for _, g in groups], ratios)
    model = remove_lane_channels(model, groups, drops)
    new_config = model.config
    report["widths_after"] = lane_widths(model)
    if config.finetune_epochs > 0:
        phase = train(config.finetune_epochs, config.seed + 1)
        report["finetune_history"] = run_epochs(model, len(frames), loss, phase, progress, "lanes finetune")
    report["denormals_zeroed"] = flush_denormal_weights(model)
    model.eval()
    return LaneDetector(new_config, model), report

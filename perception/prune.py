"""Structured weight pruning of the pillar detector with ADMM (Zhang et al., ECCV 2018).

The paper's problem: ``min F({W_i})`` subject to ``W_i ∈ S_i = {W | card(W) ≤ l_i}``. With a
*structured* (filter) constraint ``S_i`` = "at most ``k_i`` non-zero output channels" the sparsity is
removable, so the CPU speed-up is real. ADMM splits ``W_i = Z_i`` with scaled duals ``U_i`` and
alternates (Zhang et al. 2018, Eq. 5–8)::

    W ← argmin_W  F(W) + Σ_i ρ/2 ‖W_i − Z_i + U_i‖²     (a few SGD/Adam steps on the augmented loss)
    Z_i ← Π_{S_i}(W_i + U_i)                            (Euclidean projection: keep the k_i channels
                                                          with the largest L2 norm, zero the rest)
    U_i ← U_i + W_i − Z_i

with ``ρ`` raised by ``rho_growth`` at every Z/U update. A channel's parameters are its conv filter
plus its BatchNorm scale and shift, so that a zeroed channel outputs exactly 0 after BN + ReLU.
After ADMM the weights are hard-projected onto ``S_i`` (network output unchanged by the removal that
follows), the zero channels are **physically removed** with ``torch-pruning``'s dependency graph
(which also shrinks the BN layers, the consumers' input channels and the concatenation into the head),
and the smaller network is fine-tuned (masked retraining is unnecessary: the channels are gone).

Pruned layers: the pillar feature net's Linear (its width is the pseudo-image depth, i.e. the input
of the costliest conv; removed by hand since the scatter is not traceable), every conv of the
backbone blocks and every up-sampling layer of :class:`DenseNet`; the 1×1 head convs (their outputs
are the predictions) are kept.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from cavshield.perception.data import Frame
from cavshield.perception.detector import Detector, DetectorConfig, PointPillars
from cavshield.perception.train import DetectionBatcher, TrainConfig, run_epochs


@dataclasses.dataclass(frozen=True)
class ADMMSchedule:
    """The ADMM and fine-tuning schedule shared by the detector's and the lane net's pruning."""

    rho: float = 1e-3
    """Initial ADMM penalty ρ."""
    rho_growth: float = 1.6
    """Factor applied to ρ at every Z/U update."""
    admm_epochs: int = 3
    """Epochs of ADMM training on the unpruned network."""
    updates_per_epoch: int = 2
    """Z/U updates per epoch."""
    finetune_epochs: int = 3
    """Epochs of fine-tuning of the physically pruned network."""
    lr: float = 1e-3
    """Peak learning rate of both phases."""
    threads: int = 1
    """``torch.set_num_threads`` during training."""
    seed: int = 0

    def check_schedule(self) -> None:
        """``ValueError`` naming the configuration class for ρ ≤ 0, ρ growth < 1, negative epochs, or fewer than
        one Z/U update per epoch."""
        name = type(self).__name__
        if self.rho <= 0 or self.rho_growth < 1.0:
            raise ValueError(f"{name}.rho must be > 0 and rho_growth >= 1")
        if self.admm_epochs < 0 or self.finetune_epochs < 0 or self.updates_per_epoch < 1:
            raise ValueError(f"{name} epochs must be >= 0 and updates_per_epoch >= 1")


@dataclasses.dataclass(frozen=True)
class PruneConfig(ADMMSchedule):
    """The detector's pruning: :class:`ADMMSchedule` and the channel cardinality."""

    keep_ratio: float = 0.2
    """Fraction of output channels kept in every pruned layer (l_i / n_i, channel cardinality)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.keep_ratio <= 1.0:
            raise ValueError(f"PruneConfig.keep_ratio must be in (0, 1], got {self.keep_ratio}")
        self.check_schedule()


def prunable_layers(model: PointPillars) -> list[tuple[nn.Module, nn.Module]]:
    """(layer, its BatchNorm) of every pruned layer: the pillar net's Linear, then every conv /
    transposed conv of the backbone and up-sampling (module docstring)."""
    out = [(model.pfn_linear, model.pfn_bn)]
    for seq in list(model.dense.blocks) + list(model.dense.ups):
        mods = list(seq)
        for a, b in zip(mods, mods[1:]):
            if isinstance(a, (nn.Conv2d, nn.ConvTranspose2d)) and isinstance(b, nn.BatchNorm2d):
                out.append((a, b))
    return out


def _out_dim(conv: nn.Module) -> int:
    return 1 if isinstance(conv, nn.ConvTranspose2d) else 0


def channel_params(conv: nn.Module, bn: nn.Module | None) -> torch.Tensor:
    """Parameters of each output channel as rows (C_out, n): filter, BN weight, BN bias (without a
    BatchNorm: filter and the layer's own bias)."""
    w = conv.weight.transpose(0, 1) if _out_dim(conv) == 1 else conv.weight
    parts = [w.reshape(w.shape[0], -1)]
    if bn is not None:
        parts += [bn.weight[:, None], bn.bias[:, None]]
    elif conv.bias is not None:
        parts.append(conv.bias[:, None])
    return torch.cat(parts, dim=1)


def group_params(group: Sequence[tuple[nn.Module, nn.Module | None]]) -> torch.Tensor:
    """Rows (C_out, n) of a channel group: layers whose outputs are added (a residual block's last
    conv and its shortcut) share their channel indices, so their rows are concatenated."""
    return torch.cat([channel_params(c, b) for c, b in group], dim=1)


def project_channels(rows: torch.Tensor, keep: int) -> torch.Tensor:
    """Euclidean projection onto "at most ``keep`` non-zero rows": zero all but the largest-norm rows."""
    norms = rows.norm(dim=1)
    idx = torch.argsort(norms, descending=True, stable=True)[:keep]
    out = torch.zeros_like(rows)
    out[idx] = rows[idx]
    return out


def n_keep(channels: int, keep_ratio: float) -> int:
    """Channels kept: ``max(1, round(keep_ratio · channels))``.

    >>> n_keep(64, 0.35)
    22
    """
    return max(1, int(round(keep_ratio * channels)))


class ADMM:
    """State ``Z_i, U_i`` of the ADMM splitting for the pruned channel groups of a model.

    ``groups`` (default: every layer of :func:`prunable_layers` of a :class:`PointPillars`, each its
    own group) lists the channel groups; ``keep_ratio`` is one ratio or one per group.
    """

    def __init__(self, model: nn.Module, keep_ratio, rho: float, groups=None):
        self.groups = [[layer] for layer in prunable_layers(model)] if groups is None else [list(g) for g in groups]
        ratios = [keep_ratio] * len(self.groups) if np.isscalar(keep_ratio) else list(keep_ratio)
        if len(ratios) != len(self.groups):
            raise ValueError(f"ADMM: {len(ratios)} keep ratios for {len(self.groups)} groups")
        self.keep = [n_keep(group_params(g).shape[0], r) for g, r in zip(self.groups, ratios)]
        self.rho = rho
        with torch.no_grad():
            self.Z = [project_channels(group_params(g), k) for g, k in zip(self.groups, self.keep)]
        self.U = [torch.zeros_like(z) for z in self.Z]

    def penalty(self) -> torch.Tensor:
        """``Σ_i ρ/2 ‖W_i − Z_i + U_i‖²`` (differentiable in W)."""
        total = 0.0
        for g, z, u in zip(self.groups, self.Z, self.U):
            total = total + (group_params(g) - z + u).pow(2).sum()
        return 0.5 * self.rho * total

    @torch.no_grad()
    def update(self, rho_growth: float) -> None:
        """Z ← Π(W + U); U ← U + W − Z; ρ ← growth · ρ."""
        for i, (g, k) in enumerate(zip(self.groups, self.keep)):
            w = group_params(g)
            self.Z[i] = project_channels(w + self.U[i], k)
            self.U[i] = self.U[i] + w - self.Z[i]
        self.rho *= rho_growth

    @torch.no_grad()
    def primal_residual(self) -> float:
        """``Σ ‖W_i − Z_i‖² / Σ ‖W_i‖²`` (0 when the weights satisfy the constraint)."""
        num = den = 0.0
        for g, z in zip(self.groups, self.Z):
            w = group_params(g)
            num += float((w - z).pow(2).sum())
            den += float(w.pow(2).sum())
        return num / max(den, 1e-12)


@torch.no_grad()
def zero_channels(layer: nn.Module, bn: nn.Module | None, drop: list[int]) -> None:
    """Zero output channels ``drop`` of a layer: filter, BN scale and shift (or the layer's bias)."""
    if not drop:
        return
    if _out_dim(layer) == 1:
        layer.weight[:, drop] = 0
    else:
        layer.weight[drop] = 0
    if bn is not None:
        bn.weight[drop] = 0
        bn.bias[drop] = 0
    elif layer.bias is not None:
        layer.bias[drop] = 0


@torch.no_grad()
def hard_prune_groups(groups, keep_ratios) -> list[list[int]]:
    """Zero all but the largest-norm channels of every group (``keep_ratios`` one per group); the
    zeroed indices of each group."""
    out = []
    for group, ratio in zip(groups, keep_ratios):
        rows = group_params(group)
        k = n_keep(rows.shape[0], ratio)
        order = torch.argsort(rows.norm(dim=1), descending=True, stable=True)
        drop = sorted(int(i) for i in order[k:])
        for layer, bn in group:
            zero_channels(layer, bn, drop)
        out.append(drop)
    return out


@torch.no_grad()
def hard_prune_indices(model: PointPillars, keep_ratio: float) -> list[tuple[nn.Module, list[int]]]:
    """Zero all but the largest-norm channels of every pruned layer; return the zeroed indices."""
    layers = prunable_layers(model)
    drops = hard_prune_groups([[layer] for layer in layers], [keep_ratio] * len(layers))
    return [(conv, drop) for (conv, _), drop in zip(layers, drops)]


@torch.no_grad()
def _remove_pfn_channels(model: PointPillars, drop: list[int]) -> None:
    """Remove pillar-net channels by hand (the scatter is not traceable): Linear rows, BN1d entries,
    and the matching input channels of the first backbone conv."""
    keep = [i for i in range(model.pfn_linear.out_features) if i not in set(drop)]
    idx = torch.tensor(keep, dtype=torch.long)
    lin = nn.Linear(model.pfn_linear.in_features, len(keep), bias=False)
    lin.weight.copy_(model.pfn_linear.weight[idx])
    bn = nn.BatchNorm1d(len(keep), eps=model.pfn_bn.eps, momentum=model.pfn_bn.momentum)
    for name in ("weight", "bias"):
        getattr(bn, name).copy_(getattr(model.pfn_bn, name)[idx])
    for name in ("running_mean", "running_var"):
        getattr(bn, name).copy_(getattr(model.pfn_bn, name)[idx])
    bn.num_batches_tracked.copy_(model.pfn_bn.num_batches_tracked)
    bn.train(model.pfn_bn.training)
    first = model.dense.blocks[0][0]
    first.weight = nn.Parameter(first.weight[:, idx].clone())
    first.in_channels = len(keep)
    model.pfn_linear, model.pfn_bn = lin, bn


def remove_channels(model: PointPillars, drops: Sequence[tuple[nn.Module, list[int]]]) -> DetectorConfig:
    """Physically remove the zeroed channels (pillar net by hand, dense part with torch-pruning's
    dependency graph); returns the new config (also set on ``model``)."""
    import torch_pruning as tp

    drops = list(drops)
    pfn_drop = [d for layer, d in drops if layer is model.pfn_linear]
    if pfn_drop and pfn_drop[0]:
        _remove_pfn_channels(model, pfn_drop[0])
    dense = model.dense
    ny, nx = model.config.pillars.grid_shape
    example = torch.zeros(1, model.pfn_linear.out_features, ny, nx)
    was_training = dense.training
    dense.eval()
    graph = tp.DependencyGraph().build_dependency(dense, example_inputs=example)
    for conv, drop in drops:
        if not drop or isinstance(conv, nn.Linear):
            continue
        group = graph.get_pruning_group(conv, tp.prune_conv_out_channels, idxs=list(drop))
        if not graph.check_pruning_group(group):
            raise RuntimeError(f"torch-pruning refused to prune {conv}")
        group.prune()
    dense.train(was_training)
    blocks = tuple(tuple(m.out_channels for m in block if isinstance(m, nn.Conv2d)) for block in dense.blocks)
    ups = tuple(seq[0].out_channels for seq in dense.ups)
    config = dataclasses.replace(
        model.config, pfn_channels=model.pfn_linear.out_features, block_channels=blocks, up_channels=ups
    )
    model.config = config
    return config


def run_admm_epochs(
    model: nn.Module,
    admm: ADMM,
    n_frames: int,
    loss: Callable[[np.ndarray], torch.Tensor],
    train: TrainConfig,
    schedule: ADMMSchedule,
    progress: bool,
    label: str,
) -> tuple[list, float]:
    """The ADMM phase: ``train.epochs`` epochs of ``loss`` + ``admm.penalty`` (the W-step), with
    ``schedule.updates_per_epoch`` Z/U updates per epoch, each growing ρ by ``schedule.rho_growth``.

    Returns the loss history of :func:`cavshield.perception.train.run_epochs` and the final primal residual
    ‖W − Z‖²/‖W‖².
    """
    steps_per_epoch = max(1, int(np.ceil(n_frames / train.batch_size)))
    every = max(1, steps_per_epoch // schedule.updates_per_epoch)

    def after(step: int) -> None:
        if (step + 1) % every == 0:
            admm.update(schedule.rho_growth)

    history = run_epochs(model, n_frames, loss, train, progress, label, extra_loss=admm.penalty, after_step=after)
    return history, admm.primal_residual()


def prune_detector(
    detector: Detector, frames: Sequence[Frame], config: PruneConfig = PruneConfig(), progress: bool = False
) -> tuple[Detector, dict]:
    """ADMM → hard projection → physical removal → fine-tuning (module docstring).

    Returns the pruned detector (a new object; ``detector`` is untouched) and a report with the ADMM
    loss history, the final primal residual, the widths before and after, and the fine-tune history.
    """
    torch.manual_seed(config.seed)
    model = copy.deepcopy(detector.model)
    batcher = DetectionBatcher(frames, detector.config)
    report = {"widths_before": _widths(detector.config)}
    if config.admm_epochs > 0:
        train = TrainConfig(
            epochs=config.admm_epochs, batch_size=4, lr=config.lr, seed=config.seed, threads=config.threads
        )
        admm = ADMM(model, config.keep_ratio, config.rho)
        loss = lambda idx: batcher.loss(model, idx)  # noqa: E731
        history, residual = run_admm_epochs(model, admm, len(frames), loss, train, config, progress, "admm")
        report["admm_history"], report["admm_primal_residual"] = history, residual
    drops = hard_prune_indices(model, config.keep_ratio)
    new_config = remove_channels(model, drops)
    pruned = Detector(new_config, model)
    report["widths_after"] = _widths(new_config)
    if config.finetune_epochs > 0:
        train = TrainConfig(
            epochs=config.finetune_epochs, batch_size=4, lr=config.lr, seed=config.seed + 1, threads=config.threads
        )
        batcher.config = new_config
        report["finetune_history"] = run_epochs(
            model, len(frames), lambda idx: batcher.loss(model, idx), train, progress, "finetune"
        )
    from cavshield.perception.train import flush_denormal_weights

    report["denormals_zeroed"] = flush_denormal_weights(model)
    model.eval()
    pruned.refresh()
    return pruned, report


def _widths(config: DetectorConfig) -> list:
    """``[[pfn], [block 1 widths], [block 2], [block 3], [up widths]]``."""
    return [[config.pfn_channels]] + [list(b) for b in config.block_channels] + [list(config.up_channels)]


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))

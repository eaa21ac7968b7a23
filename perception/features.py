"""The learned shared-vision source for the V2V layer, and the perception bounds handed to the shield.

:class:`LearnedFeatures` implements :class:`cavshield.env.sensing.v2v.FeatureSource`: for every valid ego it converts
the simulator state into a :class:`cavshield.perception.scene.Scene` (:func:`scene_from_traffic`), renders the
camera image and LIDAR sweep, runs the lane net, the (pruned) detector and the fusion, and fills the
env's detection slots from the fused vehicles:

* **ahead slots** (own / left / right lane): the slot's ground-truth candidate (``geometry.index``) is
  associated with the nearest fused detection within :data:`cavshield.perception.evaluation.MATCH_GATE`;
  unmatched → the slot is empty (a missed detection; in particular every vehicle outside the
  detector's range, x ∈ [0, 40.96] m, |y| ≤ 10.24 m by default, is missed). ``lane`` is the *fused* lane index (it can be
  wrong), ``distance`` / ``alpha`` / ``rotation`` the fused values, ``arc_offset`` the detected ``x``,
  ``gap = x − (L_ego + l_detected) / 2``.
* **rear slots**: the pillar detector looks forward only (as PointPillars on KITTI), so the rear slots
  come from the ``fallback`` source (default :class:`cavshield.env.sensing.v2v.OracleFeatures`).
* ``rel_speed`` is not estimated by the single-frame pipeline: it comes from the fallback.

Error bounds: :class:`PerceptionBounds` holds the **measured** ``quantile`` (default 99th percentile)
of the absolute errors on held-out frames (``cavshield perception evaluate --json`` /
``cavshield.perception.bench``); they are statistical bounds — about 1 % of matched detections exceed them —
and they are what this source reports in ``distance_error_bound`` / ``angle_error_bound`` (the
speed bound is the fallback's). :meth:`PerceptionBounds.uncertainty_bounds` hands the position bound to the
shield as its :class:`cavshield.shield.uncertainty.UncertaintyBounds`.

Cost: one full sensor render + three networks per ego and step (tens of ms each): meant for
evaluation runs, not for RL training at scale.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.perception.data import atomic_write
from cavshield.perception.evaluation import MATCH_GATE, shared_vision_step
from cavshield.perception.fusion import match_by_centre
from cavshield.perception.scene import scene_from_traffic
from cavshield.perception.sensors import LidarConfig, render_camera, scan_lidar
from cavshield.shield.uncertainty import UncertaintyBounds


@dataclasses.dataclass(frozen=True)
class PerceptionBounds:
    """Measured error quantiles of the shared-vision features (module docstring).

    These are *statistical* bounds: by construction ``1 - quantile`` of the measured errors (1 % at the
    default 0.99) exceed them, and missed detections (``miss_rate``) are not bounded at all. The shield's
    guarantee holds only for errors inside the bounds it is given, so handing these quantiles to the shield
    (:meth:`uncertainty_bounds`) gives a guarantee conditional on the quantile, not a worst case:
    use ``from_fusion_evaluation(result, worst_case=True)`` (the largest error seen, ``quantile = 1.0``)
    plus a margin where a worst case is wanted.
    """

    distance_error_bound: float
    """Quantile of |distance error|. [m]"""
    longitudinal_error_bound: float
    """Quantile of |x error| (along the ego heading). [m]"""
    lateral_error_bound: float
    """Quantile of |y error|. [m]"""
    angle_error_bound: float
    """Larger of the quantiles of |alpha error| and |rotation error|. [rad]"""
    lane_error_rate: float
    """Fraction of matched vehicles with a wrong lane index."""
    miss_rate: float
    """Fraction of detectable vehicles in range not matched by any detection."""
    quantile: float = 0.99
    """The quantile used."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"PerceptionBounds.{f.name} must be finite and >= 0, got {v!r}")

    @property
    def position_error_bound(self) -> float:
        """Bound on a detected vehicle's distance and along-heading position (gap, arc offset): the larger of
        the distance and longitudinal quantiles. [m]"""
        return max(self.distance_error_bound, self.longitudinal_error_bound)

    def uncertainty_bounds(self, speed_error: float = 0.0, message_age: float = 0.0) -> UncertaintyBounds:
        """The shield's :class:`cavshield.shield.uncertainty.UncertaintyBounds`: ``position_error`` =
        :attr:`position_error_bound` [m]; ``speed_error`` [m/s] and ``message_age`` [s] are the caller's (the
        single-frame pipeline measures no speed, and the age is the V2V channel's)."""
        return UncertaintyBounds(self.position_error_bound, speed_error, message_age)

    @classmethod
    def from_fusion_evaluation(cls, result: dict, worst_case: bool = False) -> PerceptionBounds:
        """From :func:`cavshield.perception.evaluation.evaluate_fusion`'s result: 99th percentiles, or with
        ``worst_case=True`` the largest error measured (``quantile = 1.0``).

        Raises ``ValueError`` when no detection was matched (nothing was measured)."""
        if result.get("matched", 1) == 0:
            raise ValueError("no detection matched a ground-truth vehicle: the error bounds cannot be measured")
        e = result["errors"]
        key = "max" if worst_case else "p99"
        return cls(
            distance_error_bound=e["distance"][key],
            longitudinal_error_bound=e["x"][key],
            lateral_error_bound=e["y"][key],
            angle_error_bound=max(e["alpha"][key], e["rotation"][key]),
            lane_error_rate=1.0 - result["lane_accuracy"],
            miss_rate=1.0 - result["recall"],
            quantile=1.0 if worst_case else 0.99,
        )

    def save(self, path: Path) -> None:
        atomic_write(Path(path), lambda tmp: Path(tmp).write_text(json.dumps(dataclasses.asdict(self), indent=2)))

    @classmethod
    def load(cls, path: Path) -> PerceptionBounds:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"bounds file {path} does not exist")
        try:
            return cls(**json.loads(path.read_text()))
        except (TypeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path} is not a perception-bounds file ({error})") from error


class LearnedFeatures:
    """:class:`cavshield.env.sensing.v2v.FeatureSource` backed by the learned lane net + detector + fusion."""

    def __init__(
        self,
        lanes,
        detector,
        bounds: PerceptionBounds,
        n_lanes: int = 3,
        lidar: LidarConfig = LidarConfig(),
        fallback: Any | None = None,
        curvature: float = 0.0,
    ):
        from cavshield.env.sensing.v2v import OracleFeatures

        self.lanes = lanes
        self.detector = detector
        self.bounds = bounds
        self.n_lanes = n_lanes
        self.lidar = lidar
        self.fallback = fallback if fallback is not None else OracleFeatures()
        self.curvature = curvature

    def __call__(self, state, geometry, rng: np.random.Generator):
        base = self.fallback(state, geometry, rng)
        B, E, S = geometry.shape
        present = base.present.copy()
        index = base.index.copy()
        fields = {
            k: getattr(base, k).astype(np.float64).copy()
            for k in ("distance", "alpha", "rotation", "gap", "arc_offset")
        }
        lane = base.lane.copy()
        ahead = np.arange(S) < 3
        for b in range(B):
            for e in range(E):
                if not state.valid[b, e] or not geometry.present[b, e, :3].any():
                    present[b, e, :3] = False
                    continue
                scene = scene_from_traffic(state, b, e, self.n_lanes, self.curvature)
                image = render_camera(scene, self.lanes.config.camera, rng)
                cloud = scan_lidar(scene, self.lidar, rng)
                fused, _ = shared_vision_step(self.lanes, self.detector, image, cloud)
                for k in np.flatnonzero(ahead):
                    j = geometry.index[b, e, k]
                    if not geometry.present[b, e, k] or j < 0:
                        present[b, e, k] = False
                        continue
                    true_xy = np.array([[geometry.arc_offset[b, e, k], state.d[b, e] - state.d[b, j]]])
                    m = match_by_centre(np.column_stack([fused.x, fused.y]), true_xy, MATCH_GATE)[0]
                    if m < 0:
                        present[b, e, k] = False
                        index[b, e, k] = -1
                        continue
                    present[b, e, k] = True
                    index[b, e, k] = j
                    lane[b, e, k] = fused.lane[m] if fused.lane[m] >= 0 else geometry.lane[b, e, k]
                    fields["distance"][b, e, k] = fused.distance[m]
                    fields["alpha"][b, e, k] = fused.alpha[m]
                    fields["rotation"][b, e, k] = fused.rotation[m]
                    fields["arc_offset"][b, e, k] = fused.x[m]
                    fields["gap"][b, e, k] = fused.x[m] - 0.5 * (state.length[b, e] + state.length[b, j])
        return dataclasses.replace(
            base,
            present=present,
            index=np.where(present, index, -1),
            lane=lane,
            **fields,
            distance_error_bound=np.where(ahead, self.bounds.position_error_bound, base.distance_error_bound),
            angle_error_bound=np.where(ahead, self.bounds.angle_error_bound, base.angle_error_bound),
        )

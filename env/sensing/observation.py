"""Fixed-size per-CAV observation vector: own state, own sensors, shared actions and shared vision.

The paper's observation of a CAV (Han et al., AAAI-23, Sec. "Observation"): (i) its own onboard
sensors, (ii) its position, velocity and acceleration, (iii) the processed shared vision and the
actions of its immediate leaders in its current and neighbouring lanes, received over V2V. The own
state adds, beyond the paper, the CAV's own desired (cruise set) speed, which a real CAV knows and the
rule-based baselines (MOBIL, gap acceptance) use, so the policy can tell whether it is being held up.
Here every part is a fixed block with explicit presence flags (masks), all values scaled to O(1) and clipped to
``[-1, 1]`` (the observation space is ``Box(-1, 1, (obs_size,), float32)``). Absent entries are 0.

The vector's layout (blocks, indices, scales) and its reader (:class:`ObservationLayout`) are in
:mod:`cavshield.env.sensing.observation_layout`.

Two implementations: :func:`build_observation` (vectorised numpy over an :class:`cavshield.env.sensing.v2v.Received`,
the reference) and :func:`fused_observation` (one numba-compiled pass straight from the V2V link
table; used by :meth:`cavshield.env.agents.sensing_v2v.SensingAndV2V.observe` when numba is installed); they agree to
float32 round-off (tested).

Shared positions are as sent (``age`` steps ago), not extrapolated: the age is in the vector so the
policy can discount them. Relative quantities towards the receiver are computed by the receiver from
the message and its own state (e.g. a shared detection's arc offset to the receiver is the sender's
offset plus the detection's offset from the sender).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel
from cavshield.env.sensing.detections import N_SLOTS, Detections
from cavshield.env.sensing.observation_layout import (
    DESIRED_SPEED_INDEX,
    N_BEHAVIOURS,
    OBS_BOUND,
    OBS_SIZE,
    SENDER_HEADER,
    SENDER_SIZE,
    SENSOR_FEATURES,
    SENSOR_START,
    SHARED_FEATURES,
    V2V_START,
    ObservationConfig,
)
from cavshield.env.sensing.v2v import N_SENDERS, Received
from cavshield.env.state import LANE_WIDTH, TrafficState

_EYE = np.eye(N_BEHAVIOURS, dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class AgentObs:
    """Observations of the ``C`` CAVs of ``B`` episodes.

    Fields:
        features: float32 ``(B, C, F)``, layout in the module docstring, values in ``[-1, 1]``.
        mask: bool ``(B, C)``, the agent slot holds a live CAV.
    """

    features: np.ndarray
    mask: np.ndarray


def _wrap_offset(delta: np.ndarray, road_length: np.ndarray) -> np.ndarray:
    """Signed ring offset in ``[-L/2, L/2)``. [m]"""
    return (delta + 0.5 * road_length) % road_length - 0.5 * road_length


def build_observation(
    state: TrafficState,
    detections: Detections,
    received: Received,
    config: ObservationConfig,
    n_lanes: int,
    lane_change_duration: float,
) -> AgentObs:
    """Observation vectors of the ``C`` CAVs (the first ``C`` slots; ``C`` from ``detections``).

    Args:
        state: ground-truth state (the CAV's own state is known exactly: IMU / odometry).
        detections: the CAVs' own processed vision ``(B, C, N_SLOTS)``.
        received: :meth:`cavshield.env.sensing.v2v.V2VChannel.received` ``(B, C, N_SENDERS)``.
        config: scales and sharing flags.
        n_lanes: number of lanes ``K``.
        lane_change_duration: duration of a lane change. [s]

    Returns:
        :class:`AgentObs` with ``features`` ``(B, C, OBS_SIZE)`` float32.
    """
    batch, n_cav, n_slots = detections.shape
    if n_slots != N_SLOTS or received.present.shape != (batch, n_cav, N_SENDERS):
        raise ValueError(
            f"build_observation: detections {detections.shape} / received "
            f"{received.present.shape} do not fit (B, C) = {(batch, n_cav)}"
        )
    if n_lanes < 1 or not lane_change_duration > 0:
        raise ValueError(
            f"build_observation: n_lanes must be >= 1 and lane_change_duration > 0, got "
            f"{n_lanes}, {lane_change_duration}"
        )
    v_scale, a_scale = config.speed_scale, config.accel_scale
    inv_rs = 1.0 / config.sensors.sensor_range
    inv_rv = 1.0 / (config.v2v.comm_range + config.sensors.sensor_range)
    inv_pi = 1.0 / math.pi
    out = np.zeros((batch, n_cav, OBS_SIZE), dtype=np.float32)

    # Own state.
    c = slice(0, n_cav)
    speed = state.speed[:, c]
    lane = state.lane[:, c]
    target = state.target_lane[:, c]
    out[..., 0] = speed / v_scale
    out[..., 1] = state.accel[:, c] / a_scale
    out[..., 2] = lane / max(n_lanes - 1, 1)
    out[..., 3] = (state.d[:, c] - lane * LANE_WIDTH) / LANE_WIDTH
    out[..., 4] = state.lane_change_elapsed[:, c] / lane_change_duration
    out[..., 5] = target < lane
    out[..., 6] = target > lane
    out[..., 7] = lane > 0
    out[..., 8] = lane < n_lanes - 1
    behaviour = np.clip(state.behaviour[:, c], 0, N_BEHAVIOURS - 1)
    out[..., 9 : 9 + N_BEHAVIOURS] = _EYE[behaviour]
    out[..., DESIRED_SPEED_INDEX] = state.desired_speed[:, c] / v_scale

    # Own sensors, written straight into views of `out` (no stacked temporaries).
    # Feature-major blocks: every write below moves contiguous runs of N_SLOTS values.
    sensor = np.reshape(out[..., SENSOR_START:V2V_START], (batch, n_cav, SENSOR_FEATURES, N_SLOTS), copy=False)
    m = detections.present
    sensor[:, :, 0] = m
    # np.where, not a product with the mask: a learned FeatureSource may leave inf / NaN at absent entries.
    masked = lambda value: np.where(m, value, 0.0)  # noqa: E731
    sensor[:, :, 1] = masked(detections.distance) * inv_rs
    sensor[:, :, 2] = masked(detections.gap) * inv_rs
    sensor[:, :, 3] = masked(detections.arc_offset) * inv_rs
    sensor[:, :, 4] = masked(detections.rel_speed) * (1.0 / v_scale)
    sensor[:, :, 5] = masked(detections.alpha) * inv_pi
    sensor[:, :, 6] = masked(detections.rotation) * inv_pi

    # V2V senders (received values are already zero where absent).
    blocks = np.reshape(out[..., V2V_START:], (batch, n_cav, N_SENDERS, SENDER_SIZE), copy=False)
    present = received.present
    pf = present.astype(np.float32)
    own_speed = speed[:, :, None].astype(np.float32)
    sender_offset = (_wrap_offset(received.s - state.s[:, c, None], state.road_length[:, None, None]) * pf).astype(
        np.float32
    )
    blocks[..., 0] = pf
    blocks[..., 1] = received.age / max(config.v2v.max_age_steps, 1)
    blocks[..., 2] = sender_offset * inv_rv
    blocks[..., 3] = (received.lane - lane[:, :, None]) * (pf * 0.5)
    blocks[..., 4] = (received.speed - own_speed) * (pf / v_scale)
    blocks[..., 5] = received.accel / a_scale
    blocks[..., 6] = received.lane_change_elapsed / lane_change_duration
    if config.share_actions:
        code = np.clip(received.behaviour, 0, N_BEHAVIOURS - 1)
        blocks[..., 7 : 7 + N_BEHAVIOURS] = _EYE[code] * pf[..., None]
    if config.share_vision:
        vis = received.vision
        shared = np.reshape(
            blocks[..., SENDER_HEADER:], (batch, n_cav, N_SENDERS, SHARED_FEATURES, N_SLOTS), copy=False
        )
        vm = vis.present.astype(np.float32)
        own_lane = lane[:, :, None, None].astype(np.float32)
        shared[..., 0, :] = vm
        shared[..., 1, :] = (vis.lane - own_lane) * (vm * 0.5)
        shared[..., 2, :] = (sender_offset[..., None] + vis.arc_offset) * (vm * np.float32(inv_rv))
        shared[..., 3, :] = vis.distance * np.float32(inv_rs)
        rel = (received.speed - own_speed)[..., None]
        shared[..., 4, :] = (vis.rel_speed + rel) * (vm * np.float32(1.0 / v_scale))
        shared[..., 5, :] = vis.alpha * np.float32(inv_pi)
        shared[..., 6, :] = vis.rotation * np.float32(inv_pi)
    np.clip(out, -OBS_BOUND, OBS_BOUND, out=out)
    mask = state.valid[:, c] & state.is_cav[:, c]
    if not mask.all():
        out[~mask] = 0.0
    return AgentObs(features=out, mask=mask)


def _observation_kernel(
    out,
    n_lanes,
    lane_width,
    lc_duration,
    v_scale,
    a_scale,
    inv_rs,
    inv_rv,
    age_scale,
    share_actions,
    share_vision,
    s,
    d,
    speed,
    desired,
    accel,
    lane,
    target,
    elapsed,
    behaviour,
    alive,
    road_length,
    o_present,
    o_distance,
    o_gap,
    o_arc,
    o_rel,
    o_alpha,
    o_rot,
    held_sender,
    age,
    hist_slot,
    vision_k,
    h_s,
    h_speed,
    h_accel,
    h_lane,
    h_elapsed,
    h_behaviour,
    v_present,
    v_lane,
    v_distance,
    v_alpha,
    v_rot,
    v_rel,
    v_arc,
):
    """Scalar loop form of :func:`build_observation` writing ``out`` (B, C, OBS_SIZE) (numba-compiled).

    ``hist_slot`` / ``vision_k`` say where each held message's sender state (history ring slot) and
    processed vision (index into the stacked ``v_*`` arrays of the distinct send times) are.
    """
    batch, n_cav = out.shape[0], out.shape[1]
    inv_pi = 1.0 / math.pi
    lane_norm = 1.0 / max(n_lanes - 1, 1)
    for b in range(batch):
        length = road_length[b]
        for i in range(n_cav):
            if not alive[b, i]:
                continue
            row = out[b, i]
            v = speed[b, i]
            ln = lane[b, i]
            vals0 = (
                v / v_scale,
                accel[b, i] / a_scale,
                ln * lane_norm,
                (d[b, i] - ln * lane_width) / lane_width,
                elapsed[b, i] / lc_duration,
            )
            for k in range(5):
                row[k] = min(max(vals0[k], -1.0), 1.0)
            row[5] = 1.0 if target[b, i] < ln else 0.0
            row[6] = 1.0 if target[b, i] > ln else 0.0
            row[7] = 1.0 if ln > 0 else 0.0
            row[8] = 1.0 if ln < n_lanes - 1 else 0.0
            row[9 + min(max(behaviour[b, i], 0), 3)] = 1.0
            row[DESIRED_SPEED_INDEX] = min(max(desired[b, i] / v_scale, -1.0), 1.0)
            for k in range(6):
                if o_present[b, i, k]:
                    base = SENSOR_START + k
                    row[base] = 1.0
                    f1 = o_distance[b, i, k] * inv_rs
                    f2 = o_gap[b, i, k] * inv_rs
                    f3 = o_arc[b, i, k] * inv_rs
                    f4 = o_rel[b, i, k] / v_scale
                    f5 = o_alpha[b, i, k] * inv_pi
                    f6 = o_rot[b, i, k] * inv_pi
                    row[base + 6] = min(max(f1, -1.0), 1.0)
                    row[base + 12] = min(max(f2, -1.0), 1.0)
                    row[base + 18] = min(max(f3, -1.0), 1.0)
                    row[base + 24] = min(max(f4, -1.0), 1.0)
                    row[base + 30] = min(max(f5, -1.0), 1.0)
                    row[base + 36] = min(max(f6, -1.0), 1.0)
            for m in range(3):
                j = held_sender[b, i, m]
                if j < 0:
                    continue
                base = V2V_START + SENDER_SIZE * m
                slot = hist_slot[b, i, m]
                offset = h_s[slot, b, j] - s[b, i]
                offset = (offset + 0.5 * length) % length - 0.5 * length
                speed_s = h_speed[slot, b, j]
                hdr = (
                    1.0,
                    age[b, i, m] / age_scale,
                    offset * inv_rv,
                    (h_lane[slot, b, j] - ln) * 0.5,
                    (speed_s - v) / v_scale,
                    h_accel[slot, b, j] / a_scale,
                    h_elapsed[slot, b, j] / lc_duration,
                )
                for k in range(7):
                    row[base + k] = min(max(hdr[k], -1.0), 1.0)
                if share_actions:
                    row[base + 7 + min(max(h_behaviour[slot, b, j], 0), 3)] = 1.0
                tk = vision_k[b, i, m]
                if share_vision and tk >= 0:
                    vbase = base + SENDER_HEADER
                    for k in range(6):
                        if v_present[tk, b, j, k]:
                            vals = (
                                (v_lane[tk, b, j, k] - ln) * 0.5,
                                (offset + v_arc[tk, b, j, k]) * inv_rv,
                                v_distance[tk, b, j, k] * inv_rs,
                                (v_rel[tk, b, j, k] + speed_s - v) / v_scale,
                                v_alpha[tk, b, j, k] * inv_pi,
                                v_rot[tk, b, j, k] * inv_pi,
                            )
                            row[vbase + k] = 1.0
                            for f in range(6):
                                row[vbase + 6 * (f + 1) + k] = min(max(vals[f], -1.0), 1.0)


_numba_observation = compile_kernel(_observation_kernel)  # optional; the numpy path is the reference

#: Backend of :meth:`cavshield.env.agents.sensing_v2v.SensingAndV2V.observe` when None: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_numba_observation)


def fused_observation(
    state: TrafficState,
    detections: Detections,
    held_sender: np.ndarray,
    age: np.ndarray,
    hist_slot: np.ndarray,
    history: dict,
    visions: list,
    vision_k: np.ndarray,
    config: ObservationConfig,
    n_lanes: int,
    lane_change_duration: float,
) -> AgentObs:
    """:func:`build_observation` in one compiled pass (no intermediate :class:`cavshield.env.sensing.v2v.Received`).

    Args:
        state, detections, config, n_lanes, lane_change_duration: as :func:`build_observation`.
        held_sender, age, hist_slot: ``(B, C, 3)`` int64 sender slot (-1 none), age [steps] and history
            ring slot of every held message.
        history: the V2V history ring (field name -> ``(R, B, N)`` arrays).
        visions: the processed vision (:class:`cavshield.env.sensing.detections.Detections`) of each distinct send time held.
        vision_k: ``(B, C, 3)`` int64 index into ``visions`` of every held message (-1 none).
    """
    if _numba_observation is None:
        raise ValueError("fused_observation: numba is not installed (use build_observation)")
    batch, n_cav, _ = detections.shape
    out = np.zeros((batch, n_cav, OBS_SIZE), dtype=np.float32)
    c = np.ascontiguousarray
    f64 = lambda x: c(x, dtype=np.float64)  # noqa: E731
    i64 = lambda x: c(x, dtype=np.int64)  # noqa: E731
    if visions:
        stack = lambda name, dtype: c(np.stack([getattr(v, name) for v in visions]), dtype=dtype)  # noqa: E731
        vis = [stack("present", np.bool_), stack("lane", np.int64)] + [
            stack(name, np.float64) for name in ("distance", "alpha", "rotation", "rel_speed", "arc_offset")
        ]
    else:
        vis = [np.zeros((1, 1, 1, 1), np.bool_), np.zeros((1, 1, 1, 1), np.int64)] + [
            np.zeros((1, 1, 1, 1)) for _ in range(5)
        ]
    alive = c(state.valid[:, :n_cav] & state.is_cav[:, :n_cav])
    _numba_observation(
        out,
        int(n_lanes),
        float(LANE_WIDTH),
        float(lane_change_duration),
        float(config.speed_scale),
        float(config.accel_scale),
        1.0 / config.sensors.sensor_range,
        1.0 / (config.v2v.comm_range + config.sensors.sensor_range),
        float(max(config.v2v.max_age_steps, 1)),
        bool(config.share_actions),
        bool(config.share_vision),
        f64(state.s),
        f64(state.d),
        f64(state.speed),
        f64(state.desired_speed),
        f64(state.accel),
        i64(state.lane),
        i64(state.target_lane),
        f64(state.lane_change_elapsed),
        i64(state.behaviour),
        alive,
        f64(state.road_length),
        c(detections.present),
        f64(detections.distance),
        f64(detections.gap),
        f64(detections.arc_offset),
        f64(detections.rel_speed),
        f64(detections.alpha),
        f64(detections.rotation),
        i64(held_sender),
        i64(age),
        i64(hist_slot),
        i64(vision_k),
        f64(history["s"]),
        f64(history["speed"]),
        f64(history["accel"]),
        i64(history["lane"]),
        f64(history["lane_change_elapsed"]),
        i64(history["behaviour"]),
        *vis,
    )
    return AgentObs(features=out, mask=state.valid[:, :n_cav] & state.is_cav[:, :n_cav])

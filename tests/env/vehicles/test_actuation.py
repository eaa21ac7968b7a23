"""The CAVs' command pipeline (cavshield.env.vehicles.actuation) alone and inside the simulator step."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.safety.hook import ShieldOutput
from cavshield.env.simulator import SimConfig, step
from cavshield.env.vehicles.actuation import ActuationPipeline, delay_steps
from tests.env._states import make_state


def _commands(k: int) -> np.ndarray:
    """The command of step k for a (2, 3) batch: distinct per step and slot, inside [-6, 3] m/s^2."""
    return np.round(np.sin(0.7 * k + np.arange(6).reshape(2, 3)) * 2.5 - 1.0, 6)


def _applied_sequence(pipeline: ActuationPipeline, n_steps: int) -> list[np.ndarray]:
    applied = []
    for k in range(n_steps):
        now, pipeline = pipeline.push(_commands(k))
        applied.append(now)
    return applied


def _delay_mismatches(applied: list[np.ndarray], initial: np.ndarray, m: int) -> list[int]:
    """Steps at which ``applied`` is not the command of m steps earlier (``initial`` before that)."""
    return [k for k, now in enumerate(applied) if not np.array_equal(now, initial if k < m else _commands(k - m))]


@pytest.mark.parametrize("m", [0, 1, 3, 5])
def test_a_command_acts_exactly_m_steps_later(m):
    """a_applied(k) = u(k - m), and the m steps before the first command act the initial acceleration."""
    initial = np.full((2, 3), 0.4)
    pipeline = ActuationPipeline.initial(initial, m)
    assert pipeline.steps == m and pipeline.pending.shape == (2, 3, m)
    assert _delay_mismatches(_applied_sequence(pipeline, 12), initial, m) == []


class _OneStepEarly(ActuationPipeline):
    """A planted bug: the newest command acts one step too early (a pipeline of m - 1)."""

    def push(self, command):
        queue = np.concatenate([self.pending, np.asarray(command, dtype=np.float64)[..., None]], axis=-1)
        return queue[..., 1].copy(), _OneStepEarly(queue[..., 1:])


def test_the_delay_check_catches_a_pipeline_one_step_short():
    initial = np.full((2, 3), 0.4)
    planted = _OneStepEarly(ActuationPipeline.initial(initial, 3).pending)
    assert _delay_mismatches(_applied_sequence(planted, 12), initial, 3) != []


def test_delay_steps_and_reset():
    assert delay_steps(0.3, 0.1) == 3 and delay_steps(0.0, 0.1) == 0 and delay_steps(0.5, 0.1) == 5
    pipeline = ActuationPipeline.initial(np.zeros((2, 3)), 2)
    _, pipeline = pipeline.push(np.ones((2, 3)))
    reset = pipeline.reset_where(np.array([True, False]), np.full((2, 3), -2.0))
    assert np.all(reset.pending[0] == -2.0)
    assert np.array_equal(reset.pending[1], pipeline.pending[1])


@pytest.mark.parametrize("steps", [-1, 1.5, True, "3", None])
def test_bad_pipeline_length_raises_naming_it(steps):
    with pytest.raises(ValueError, match="steps"):
        ActuationPipeline.initial(np.zeros((1, 2)), steps)


def test_push_of_the_wrong_shape_raises():
    with pytest.raises(ValueError, match="shape"):
        ActuationPipeline.initial(np.zeros((1, 2)), 2).push(np.zeros((1, 3)))


@pytest.mark.parametrize("delay", [-0.1, float("nan"), float("inf"), True, "0.3", 0.15, 0.25])
def test_bad_delay_raises_naming_the_field(delay):
    """δ < 0, not a number, or not an integer multiple of dt (round(δ / dt) would be a longer or shorter delay
    than configured) is refused, naming SimConfig.actuation_delay."""
    with pytest.raises(ValueError, match="SimConfig.actuation_delay"):
        SimConfig(actuation_delay=delay)


@dataclasses.dataclass
class _Scripted:
    """A hook that commands ``_commands(k)[0, slot]`` to each CAV at step k (k from the state's time)."""

    dt: float = 0.1

    def __call__(self, state, neighbours, proposed, desired_accel):
        k = int(round(float(state.time[0]) / self.dt))
        accel = np.broadcast_to(_commands(k)[0, : state.shape[1]], state.shape).copy()
        return ShieldOutput(
            behaviour=np.zeros(state.shape, np.int64),
            accel=accel,
            changed=np.zeros(state.shape, bool),
            emergency=np.zeros(state.shape, bool),
        )


def _run(delay: float, n_steps: int = 10):
    """Two CAVs 200 m apart on one lane of a 1 km ring (no interaction) under :class:`_Scripted`."""
    state = make_state([[0.0, 500.0]], [[0, 0]], speed=[[20.0, 20.0]], is_cav=[[True, True]])
    sim = SimConfig(n_lanes=1, hdv_lane_changes=False, actuation_delay=delay, speed_limit=60.0)
    pipeline = ActuationPipeline.initial(np.zeros(state.shape), sim.actuation_delay_steps)
    rng = np.random.default_rng(0)
    applied, commanded, speeds = [], [], [state.speed.copy()]
    for _ in range(n_steps):
        state, info = step(state, np.zeros((1, 2), np.int64), sim, rng, _Scripted(), actuation=pipeline)
        pipeline = info.actuation
        applied.append(info.accel[0].copy())
        commanded.append(info.shield_output.accel[0].copy())
        speeds.append(state.speed.copy())
    return np.array(applied), np.array(commanded), np.array(speeds)[:, 0]


@pytest.mark.parametrize("delay", [0.0, 0.1, 0.3, 0.5])
def test_simulator_applies_each_command_delay_over_dt_steps_later(delay):
    """In the step, the CAV's realised acceleration at step k is its command of step k - m (0 before), the
    reported shield output is the command itself, and the speed integrates the applied acceleration."""
    m = int(round(delay / 0.1))
    applied, commanded, speeds = _run(delay)
    expected = np.array([np.zeros(2) if k < m else _commands(k - m)[0, :2] for k in range(len(applied))])
    assert np.allclose(applied, expected, atol=1e-12)
    assert np.allclose(commanded, [_commands(k)[0, :2] for k in range(len(commanded))])
    assert np.allclose(np.diff(speeds, axis=0), 0.1 * applied, atol=1e-9)


def test_step_without_the_pipeline_or_of_the_wrong_length_raises():
    state = make_state([[0.0, 500.0]], [[0, 0]], is_cav=[[True, True]])
    sim = SimConfig(n_lanes=1, actuation_delay=0.3)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="actuation"):
        step(state, np.zeros((1, 2), np.int64), sim, rng, _Scripted())
    with pytest.raises(ValueError, match="ActuationPipeline of 3 steps"):
        step(
            state,
            np.zeros((1, 2), np.int64),
            sim,
            rng,
            _Scripted(),
            actuation=ActuationPipeline.initial(state.accel, 2),
        )

"""Top-down rendering: pixel colours at known vehicle positions, overlays, both views, videos, env hooks."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env import render as rd
from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.agents.pettingzoo_env import parallel_env
from cavshield.env.road import RingRoad
from cavshield.env.scenarios.freeway import FreewayConfig
from tests.env._states import make_state

ROAD = RingRoad.straight(1000.0, n_lanes=3)
# CAV slots first: CAVs in lane 0 at s = 100 m and 130 m, an HDV in lane 1 at s = 300 m (row 1 of the
# folded view: 300 - 256 = 44 m into it).
STATE = make_state([[100.0, 130.0, 300.0]], [[0, 0, 1]], is_cav=[[True, True, False]])


def _pixel(renderer, frame, s, d):
    x, y, _ = renderer.project(np.array([s]), np.array([d]))
    return tuple(int(c) for c in frame[int(y[0]), int(x[0])])


def test_folded_view_places_and_colours_vehicles_by_kind():
    """Each vehicle's body (a quarter length ahead of its centre) has its kind's colour at its (s, d)."""
    renderer = rd.TopDownRenderer(ROAD)
    frame = renderer.render(STATE, obstacle=np.array([False, False, False]))
    assert frame.shape == (renderer.height, 1024, 3) and frame.dtype == np.uint8
    assert renderer.height % 16 == 0 and renderer.rows == 4  # ceil(1000 / 256)
    assert _pixel(renderer, frame, 101.25, 0.0) == rd.CAV_COLOUR
    assert _pixel(renderer, frame, 301.25, 4.0) == rd.HDV_COLOUR
    # s = 300 m lies in row 1, 44 m from its start: x = 44 m * 4 px/m.
    x, y, _ = renderer.project(np.array([300.0]), np.array([4.0]))
    assert x[0] == pytest.approx(44.0 * 4) and y[0] == pytest.approx(renderer.row_pitch + 6.0 * 4)
    assert _pixel(renderer, frame, 200.0, 8.0) == rd.ASPHALT_COLOUR  # empty lane
    obstacle = renderer.render(STATE, obstacle=np.array([False, False, True]))
    assert _pixel(renderer, obstacle, 301.25, 4.0) == rd.OBSTACLE_COLOUR


def test_es_override_and_highlight_outlines():
    """ES, shield override and highlight outline the box edge; the body keeps its fill colour."""
    renderer = rd.TopDownRenderer(ROAD)
    frame = renderer.render(STATE, emergency=np.array([True, False]), override=np.array([False, True]), highlight=(2,))
    # The rear edge of the box (centre - length/2 + 0.1 m) lies inside the 1.5 px outline.
    assert _pixel(renderer, frame, 100.0 - 2.4, 0.0) == rd.ES_COLOUR
    assert _pixel(renderer, frame, 130.0 - 2.4, 0.0) == rd.OVERRIDE_COLOUR
    assert _pixel(renderer, frame, 300.0 - 2.4, 4.0) == rd.HIGHLIGHT_COLOUR
    assert _pixel(renderer, frame, 101.25, 0.0) == rd.CAV_COLOUR
    plain = renderer.render(STATE)
    assert _pixel(renderer, plain, 100.0 - 2.4, 0.0) == rd.CAV_COLOUR


def test_links_detections_occlusion_and_closed_lanes():
    """V2V link between the two CAVs, detection dots, darkened unseen road, hatched closed lane."""
    renderer = rd.TopDownRenderer(ROAD)
    frame = renderer.render(
        STATE, links=True, detections=True, occlusion=True, sensor_range=100.0, closed_lanes=[(2, 500.0, 560.0)]
    )
    assert _pixel(renderer, frame, 115.0, 0.0) == rd.LINK_COLOUR  # between the CAVs at 100 m and 130 m, lane 0
    assert _pixel(renderer, frame, 100.0, 0.0) == rd.DETECTION_COLOUR  # the leader CAV senses the CAV at 100 m
    assert _pixel(renderer, frame, 130.0, 0.0) == rd.DETECTION_COLOUR
    assert _pixel(renderer, frame, 300.0, 4.0) != rd.DETECTION_COLOUR  # HDV 170 m away: beyond sensor range
    assert _pixel(renderer, frame, 700.0, 4.0) == rd.OCCLUDED_COLOUR  # nobody sees 700 m
    assert _pixel(renderer, frame, 180.0, 4.0) == rd.ASPHALT_COLOUR  # within 100 m ahead of the CAV at 130 m
    closed = {_pixel(renderer, frame, s, 8.0 + dd) for s in np.arange(505.0, 555.0, 0.3) for dd in (-1.0, 0.0, 1.0)}
    assert rd.CLOSED_COLOUR in closed and rd.MARKING_COLOUR in closed
    with pytest.raises(ValueError, match="closed_lanes"):
        renderer.render(STATE, closed_lanes=[(5, 0.0, 10.0)])


def test_cartesian_view_of_a_curved_road():
    """On a stadium the vehicles are drawn on the curve, where to_cartesian puts them."""
    road = RingRoad.stadium(1000.0)
    renderer = rd.TopDownRenderer(road)
    assert renderer.view == "cartesian" and renderer.width == 1024 and renderer.height % 16 == 0
    state = make_state([[400.0, 10.0]], [[1, 0]], is_cav=[[True, False]])  # 400 m: on the first bend
    frame = renderer.render(state)
    x, y, heading = renderer.project(np.array([400.0]), np.array([4.0]))
    assert heading[0] != 0.0
    assert tuple(frame[int(y[0]), int(x[0])]) == rd.CAV_COLOUR
    assert _pixel(renderer, frame, 11.25, 0.0) == rd.HDV_COLOUR


def test_env_render_hooks():
    """BatchedEnv.render (one episode of a batch) and the PettingZoo env's rgb_array mode give frames."""
    freeway = FreewayConfig(n_vehicles=8, cav_ratio=0.5)
    core = BatchedEnv(freeway=freeway, batch_size=2, seed=0)
    core.reset()
    core.step(np.ones((2, core.n_agents), dtype=np.int64))
    frames = [core.render(episode=e) for e in (0, 1)]
    assert frames[0].shape == frames[1].shape and not np.array_equal(frames[0], frames[1])
    env = parallel_env(freeway=freeway, render_mode="rgb_array", episode_steps=3)
    env.reset(seed=0)
    assert env.render().shape[2] == 3
    assert parallel_env(freeway=freeway).render() is None


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_video_writer_round_trip(tmp_path, suffix):
    """Frames written as GIF / MP4 read back with the same count and size."""
    import imageio.v3 as iio

    renderer = rd.TopDownRenderer(ROAD)
    path = tmp_path / f"clip{suffix}"
    with rd.VideoWriter(path, fps=10) as video:
        for t in range(4):
            video.append(renderer.render(make_state([[100.0 + 5 * t]], [[0]], is_cav=[[True]])))
    back = iio.imread(path, index=None)
    assert back.shape[0] == 4 and back.shape[1:3] == (renderer.height, renderer.width)


def test_video_writer_rejects_bad_paths(tmp_path):
    """A suffix other than .gif / .mp4 or a missing folder is a ValueError naming the flag."""
    with pytest.raises(ValueError, match="--video must end in"):
        rd.VideoWriter(tmp_path / "clip.avi")
    with pytest.raises(ValueError, match="--video: folder"):
        rd.VideoWriter(tmp_path / "missing" / "clip.gif")


def test_frame_rate_is_measured(capsys):
    """frame_rate renders the default freeway and reports frames per second (printed, not asserted)."""
    fps = rd.frame_rate(frames=10)
    full = rd.frame_rate(frames=10, links=True, detections=True, occlusion=True)
    with capsys.disabled():
        print(f"\nrender: {fps:.1f} frames/s (vehicles), {full:.1f} frames/s (all overlays), one core")
    assert fps > 0 and full > 0

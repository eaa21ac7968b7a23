"""Synthetic data sets: scenes rendered by both sensors, deterministic under a seed.

Frame ``i`` of a data set with seed ``s`` is drawn with ``numpy.random.default_rng([s, i])``, so a
frame does not depend on how many frames are generated or in which order, and a held-out set is
simply another seed. Data sets are saved as ``.npz`` (written atomically) and loaded with
``allow_pickle=False``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from cavshield.perception.scene import Scene, SceneSampler
from cavshield.perception.sensors import CameraConfig, LidarConfig, points_in_boxes, render_camera, scan_lidar
from cavshield.shield.files import write_atomic


@dataclasses.dataclass(frozen=True)
class Frame:
    """One time stamp: the scene, its camera image (3, H, W) float32 and LIDAR cloud (P, 4) float32,
    and the LIDAR point count inside each ground-truth box (M,)."""

    scene: Scene
    image: np.ndarray | None
    cloud: np.ndarray | None
    box_points: np.ndarray


def generate_frames(
    n: int,
    seed: int,
    sampler: SceneSampler = SceneSampler(),
    camera: CameraConfig | None = CameraConfig(),
    lidar: LidarConfig | None = LidarConfig(),
    scenes: Iterable[Scene] | None = None,
    progress: bool = False,
) -> list[Frame]:
    """``n`` frames of seed ``seed`` (module docstring); ``camera``/``lidar`` None skips that sensor.

    ``scenes`` replaces the sampler (e.g. scenes converted from the simulator).
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    scene_list = list(scenes) if scenes is not None else None
    if scene_list is not None:
        n = len(scene_list)
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="generate", unit="frame")
    frames = []
    for i in it:
        rng = np.random.default_rng([seed, i])
        scene = scene_list[i] if scene_list is not None else sampler.sample(rng)
        image = render_camera(scene, camera, rng) if camera is not None else None
        cloud = scan_lidar(scene, lidar, rng) if lidar is not None else None
        counts = points_in_boxes(cloud, scene.boxes) if cloud is not None else np.zeros(len(scene.boxes), np.int64)
        frames.append(Frame(scene, image, cloud, counts))
    return frames


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp_path)`` then move the temporary file onto ``path`` (:func:`cavshield.shield.files.write_atomic`).

    Unlike the shared writer it refuses to create folders: a missing folder is a clear error.
    """
    path = Path(path)
    if not path.parent.exists():
        raise ValueError(f"directory {path.parent} does not exist")
    write_atomic(path, write)


def save_frames(path: Path, frames: list[Frame]) -> None:
    """Write frames to an ``.npz`` file atomically (flat arrays + offsets, no pickles)."""
    if not frames:
        raise ValueError("no frames to save")
    arrays = {
        "lane_coeffs": np.stack([f.scene.lane_coeffs for f in frames]),
        "ego_lane": np.array([f.scene.ego_lane for f in frames]),
        "dash_phase": np.array([f.scene.dash_phase for f in frames]),
        "box_offsets": np.cumsum([0] + [len(f.scene.boxes) for f in frames]),
        "boxes": np.concatenate([f.scene.boxes for f in frames]).reshape(-1, 7),
        "lane": np.concatenate([f.scene.lane for f in frames]),
        "box_points": np.concatenate([f.box_points for f in frames]),
    }
    if frames[0].image is not None:
        arrays["images"] = (np.stack([f.image for f in frames]) * 255).round().astype(np.uint8)
    if frames[0].cloud is not None:
        arrays["cloud_offsets"] = np.cumsum([0] + [len(f.cloud) for f in frames])
        arrays["clouds"] = np.concatenate([f.cloud for f in frames])

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    atomic_write(Path(path), write)


def load_frames(path: Path) -> list[Frame]:
    """Read frames written by :func:`save_frames`; a missing or malformed file raises ``ValueError``."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"data set {path} does not exist")
    try:
        z = np.load(path, allow_pickle=False)
        bo = z["box_offsets"]
        frames = []
        images = z["images"] if "images" in z else None
        clouds = z["clouds"] if "clouds" in z else None
        co = z["cloud_offsets"] if clouds is not None else None
        for i in range(len(z["ego_lane"])):
            sl = slice(bo[i], bo[i + 1])
            scene = Scene(
                z["lane_coeffs"][i], z["boxes"][sl], z["lane"][sl], int(z["ego_lane"][i]), float(z["dash_phase"][i])
            )
            img = images[i].astype(np.float32) / 255 if images is not None else None
            cloud = clouds[co[i] : co[i + 1]] if clouds is not None else None
            frames.append(Frame(scene, img, cloud, z["box_points"][sl]))
    except (KeyError, OSError, ValueError) as error:
        raise ValueError(f"{path} is not a perception data set ({error})") from error
    return frames

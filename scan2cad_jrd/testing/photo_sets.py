"""Synthetic photo sets for tests: a textured room rendered by ``synth.textures`` with exact intrinsics
and camera poses (``cameras.json``), and the room's merged mesh for surface distances."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

from scan2cad_jrd.synth.cameras import PinholeIntrinsics
from scan2cad_jrd.synth.scenes import Scene, SceneConfig, compose_scene, room_cameras
from scan2cad_jrd.synth.textures import write_photo_set

ROOM_CONFIG = SceneConfig(n_walls_range=(4, 4), n_objects_range=(3, 4), room_size_range=(4.0, 4.5))


@dataclass
class SyntheticPhotoSet:
    """A rendered photo set: ``folder/images/*.jpg`` + ``cameras.json``; the true poses by file
    name; the scene's merged mesh (vertices (V, 3), faces (F, 3)) and its bounding radius."""

    folder: Path
    images: Path
    scene: Scene
    intrinsics: PinholeIntrinsics
    world_from_camera: Dict[str, np.ndarray]
    vertices: np.ndarray
    faces: np.ndarray

    @property
    def radius(self) -> float:
        return 0.5 * float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))

    @property
    def names(self) -> List[str]:
        return sorted(self.world_from_camera)


def merged_mesh(scene: Scene) -> Tuple[np.ndarray, np.ndarray]:
    """The scene's meshes as one: vertices (V, 3), faces (F, 3)."""
    meshes = scene.labelled_meshes()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
    v = np.concatenate([m.vertices for m in meshes])
    f = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)])
    return v, f


def render_room_set(folder: Path, n_views: int = 10, width: int = 320, scene_seed: int = 0, seed: int = 3,
                    arc_deg: float = 90.0) -> SyntheticPhotoSet:
    """Render ``n_views`` photos (``width`` x 3/4 ``width``, 70 degree FOV) of a room composed with
    ``scene_seed`` along an ``arc_deg`` arc into ``folder`` (``images/*.jpg`` + ``cameras.json``)."""
    scene = compose_scene(ROOM_CONFIG, seed=scene_seed)
    cams = room_cameras(scene, n_views, seed=1, arc_deg=arc_deg)
    intr = PinholeIntrinsics.from_fov(width, width * 3 // 4, 70.0)
    write_photo_set(folder, scene, cams, intr, seed=seed)
    meta = json.loads((folder / "cameras.json").read_text())
    poses = {Path(c["file"]).name: np.asarray(c["world_from_camera"], np.float64) for c in meta["images"]}
    v, f = merged_mesh(scene)
    return SyntheticPhotoSet(folder, folder / "images", scene, intr, poses, v, f)

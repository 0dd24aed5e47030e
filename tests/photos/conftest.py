"""Fixtures of the photo tests: synthetic photo sets of a textured room (scan2cad_jrd.testing.photo_sets)
with exact intrinsics and camera poses, and the room's meshes for surface distances."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from scan2cad_jrd.testing.photo_sets import ROOM_CONFIG, SyntheticPhotoSet, merged_mesh, render_room_set


@pytest.fixture(scope="session")
def photo_helpers() -> SimpleNamespace:
    """The photo-set helpers of :mod:`scan2cad_jrd.testing.photo_sets`."""
    return SimpleNamespace(ROOM_CONFIG=ROOM_CONFIG, merged_mesh=merged_mesh, render_room_set=render_room_set)


@pytest.fixture(scope="session")
def room_photos(tmp_path_factory) -> SyntheticPhotoSet:
    """10 photos (320x240) of a textured room along a 90-degree arc."""
    return render_room_set(tmp_path_factory.mktemp("room_photos") / "set")


@pytest.fixture(scope="session")
def room_reconstruction(room_photos, tmp_path_factory):
    """``reconstruct`` of :func:`room_photos` (sparse + dense), run once per session."""
    from scan2cad_jrd.photos import DenseConfig, ReconstructConfig, reconstruct

    out = tmp_path_factory.mktemp("room_recon") / "out"
    config = ReconstructConfig(max_image_size=320, dense=DenseConfig(max_image_size=320))
    return reconstruct(room_photos.folder, out, config)

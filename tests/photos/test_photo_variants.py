"""Photo folders that are not one clean set: two unrelated sets in one folder, photos stored
sideways with an EXIF orientation tag."""
import shutil

import numpy as np
from PIL import Image

from scan2cad_jrd.geometry.surface import point_mesh_distance
from scan2cad_jrd.photos import DenseConfig, ReconstructConfig, reconstruct
from scan2cad_jrd.photos.evaluate import camera_centre_errors


def test_largest_model_kept_others_reported(photo_helpers, tmp_path):
    a = photo_helpers.render_room_set(tmp_path / "a", n_views=6, scene_seed=0)
    b = photo_helpers.render_room_set(tmp_path / "b", n_views=4, scene_seed=5, seed=9)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for prefix, s in (("a", a), ("b", b)):
        for n in s.names:
            shutil.copy(s.images / n, mixed / f"{prefix}{n}")
    r = reconstruct(mixed, tmp_path / "out", ReconstructConfig(max_image_size=320, densify=False))
    rep = r.report
    assert rep.n_reconstructions == 2
    assert rep.images_registered == [f"a{n}" for n in a.names]
    assert rep.images_failed == [f"b{n}" for n in b.names]
    assert len(rep.other_reconstructions) == 1 and rep.other_reconstructions[0]["images"] == 4
    assert rep.other_reconstructions[0]["points"] > 0
    assert "registered 6/10 images in 2 model(s)" in rep.summary()


def test_exif_rotated_photos_keep_gravity(room_photos, tmp_path):
    """Photos stored rotated 90 degrees counter-clockwise with EXIF orientation 6 (what a phone held
    upright writes): COLMAP sees sideways images; gravity must still come out right."""
    img = tmp_path / "sideways"
    img.mkdir()
    for name in room_photos.names:
        arr = np.rot90(np.asarray(Image.open(room_photos.images / name)), k=1)
        im = Image.fromarray(np.ascontiguousarray(arr))
        ex = im.getexif()
        ex[0x0112] = 6
        im.save(img / name, quality=95, exif=ex.tobytes())
    cfg = ReconstructConfig(max_image_size=320, dense=DenseConfig(max_image_size=320))
    r = reconstruct(img, tmp_path / "out", cfg)
    assert r.report.registered_fraction >= 0.9 and r.report.image_sizes == {"240x320": 10}
    np.testing.assert_array_equal(r.cameras[0].up_in_camera, [-1, 0, 0])
    al = camera_centre_errors(np.stack([c.centre for c in r.cameras]),
                              np.stack([room_photos.world_from_camera[c.name][:3, 3] for c in r.cameras]))
    true_up = np.linalg.solve(al.gt_from_sfm[:3, :3], [0.0, 0.0, 1.0])
    true_up /= np.linalg.norm(true_up)
    assert np.degrees(np.arccos(r.gravity.up_from_cameras @ true_up)) < 3.0
    assert np.degrees(np.arccos(r.gravity.up_sfm @ true_up)) < 1.0
    # Densification reads the stored (sideways) pixels too, so its points lie on the surface.
    m = al.gt_from_sfm
    d = point_mesh_distance(r.dense_cloud.points @ m[:3, :3].T + m[:3, 3], room_photos.vertices, room_photos.faces)
    assert len(d) > 20000 and np.median(d) < 0.005 * room_photos.radius

"""What the later stages read of the support stage's frame record: the support kind and how many
walls it found (the refine stage guesses a room viewpoint only when there are walls)."""
import json

from scan2cad_jrd.pipeline.items import Item
from scan2cad_jrd.pipeline.stage import Resources, StageInputs, StageResult
from scan2cad_jrd.pipeline.stages.frontend import latest_support_kind, latest_wall_count


def _inputs(tmp_path, support):
    frame = tmp_path / "frame.json"
    frame.write_text(json.dumps({"support": support}), encoding="utf-8")
    item = Item(name="scan", kind="scan", paths=(tmp_path / "scan.ply",), root=tmp_path / "scan.ply")
    up = {"denoise": StageResult(outputs={"cloud": tmp_path / "c.ply"}), "support": StageResult(outputs={"frame": frame})}
    return StageInputs(item=item, upstream=up, resources=Resources(), item_dir=tmp_path)


def test_wall_count_and_support_kind_from_the_latest_frame(tmp_path):
    room = _inputs(tmp_path, {"support_kind": "floor", "wall_planes_metric": [[1, 0, 0, -2], [0, 1, 0, -3]]})
    assert latest_wall_count(room) == 2 and latest_support_kind(room) == "floor"
    patch = _inputs(tmp_path, {"support_kind": "floor", "wall_planes_metric": []})
    assert latest_wall_count(patch) == 0
    bare = StageInputs(item=room.item, upstream={}, resources=Resources(), item_dir=tmp_path)
    assert latest_wall_count(bare) == 0 and latest_support_kind(bare) is None

"""The HDF5 store: round trip, lazy opening, checksums, corrupt files, batches, determinism."""
from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from scan2cad_jrd.database.ingest import IngestConfig
from scan2cad_jrd.database.prepare import prepare_source
from scan2cad_jrd.database.store import DatabaseWriter, SourceDatabase, write_database
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.testing.shapes import box_chair_parts, box_part


def _records(seed=0):
    cfg = IngestConfig(seed=seed)
    chair = prepare_source(box_chair_parts(), source_id="chair", category="chair", config=cfg,
                           meta={"origin": "test", "nested": {"a": np.arange(1, 3), "b": np.float32(0.5)}})
    stool = prepare_source(box_chair_parts()[:5], source_id="stool", category="chair", config=cfg)
    shelf = [box_part([0.8, 0.3, 0.02], [0, 0, z], f"board{k}", "board") for k, z in enumerate((0.0, 0.4, 0.8))]
    shelf += [box_part([0.02, 0.3, 0.82], [x, 0, 0.4], f"side{k}", "side") for k, x in enumerate((-0.41, 0.41))]
    cab = prepare_source(shelf, source_id="shelf", category="cabinet", config=cfg)
    return [chair, stool, cab]


@pytest.fixture(scope="module")
def db_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("store") / "db.h5"
    recs = _records()
    checksum = write_database(path, recs, {"note": "test"})
    return path, recs, checksum


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_round_trip_is_bytes_identical(db_file):
    path, recs, checksum = db_file
    db = SourceDatabase.open(path, verify=True)
    assert len(db) == 3 and db.ids == ["chair", "stool", "shelf"]
    assert db.categories == ["chair", "chair", "cabinet"] and db.checksum == checksum
    assert db.build_config == {"note": "test"}
    for i, r in enumerate(recs):
        s = db.get(r.source.source_id)
        o = r.source
        assert s.part_names == o.part_names and s.part_labels == o.part_labels and s.category == o.category
        for m, n in zip(s.parts, o.parts):
            _same(m.vertices, n.vertices)
            _same(m.faces, n.faces)
        for k in ("box_centers", "box_half_extents", "contacts", "contact_points"):
            _same(getattr(s, k), getattr(o, k))
        assert (s.symmetry_plane is None) == (o.symmetry_plane is None)
        if o.symmetry_plane is not None:
            _same(s.symmetry_plane, o.symmetry_plane)
        assert s.meta == o.meta
        g, h = db.geometry(i), r.geometry
        for k in ("samples", "sample_part", "default_params", "projection"):
            _same(getattr(g, k), getattr(h, k))
    assert db.get("chair").meta["nested"] == {"a": [1, 2], "b": 0.5}  # numpy values stored as JSON
    samples = db.all_samples()
    assert samples.shape == (3, 2048, 3) and samples.dtype == np.float32
    b = db.batch([2, 0])
    assert b.default_params.shape == (2, 6, 6) and b.part_mask.sum().item() == 5 + 6
    np.testing.assert_array_equal(b.samples[0].numpy(), recs[2].geometry.samples)
    with pytest.raises(KeyError):
        db.get("sofa")
    with pytest.raises(IndexError):
        db.geometry(3)


def test_open_is_lazy_and_hashes_are_checked_on_access(db_file, tmp_path):
    path, _, _ = db_file
    bad = tmp_path / "tampered.h5"
    shutil.copy(path, bad)
    with h5py.File(bad, "r+") as f:
        grp = f["sources"][f"s{1:06d}"]
        x = grp["samples"][()]
        x[0, 0] += 1e-3
        grp["samples"][...] = x
    db = SourceDatabase.open(bad)  # only the index is read
    assert db.get(0).source_id == "chair" and db.geometry(2).n_parts == 5
    with pytest.raises(InputError, match="checksum mismatch") as e:
        db.geometry(1)
    assert e.value.path == str(bad)
    with pytest.raises(InputError):
        SourceDatabase.open(bad, verify=True)


def test_corrupt_truncated_and_foreign_files_are_refused(db_file, tmp_path):
    path, _, _ = db_file
    data = path.read_bytes()
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"not an hdf5 file at all" * 10)
    for p in (truncated, garbage, tmp_path / "missing.h5"):
        with pytest.raises(InputError) as e:
            db = SourceDatabase.open(p)
            db.verify()
        assert str(p) in str(e.value)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(InputError, match="not a source database"):
        SourceDatabase.open(foreign)


@pytest.mark.parametrize("attr, value, match", [
    ("format", "someone.elses_format", "wrong format"),
    ("version", 99, "unsupported database version"),
    ("checksum", "0" * 64, "checksum mismatch"),
])
def test_wrong_format_version_or_checksum(db_file, tmp_path, attr, value, match):
    path, _, _ = db_file
    p = tmp_path / "changed.h5"
    shutil.copy(path, p)
    with h5py.File(p, "r+") as f:
        f.attrs[attr] = value
    with pytest.raises(InputError, match=match) as e:
        SourceDatabase.open(p)
    assert e.value.path == str(p)


def test_edited_index_is_a_checksum_mismatch(db_file, tmp_path):
    path, _, _ = db_file
    p = tmp_path / "index.h5"
    shutil.copy(path, p)
    with h5py.File(p, "r+") as f:
        text = f["index"].asstr()[()].replace('"cabinet"', '"sofa"')
        del f["index"]
        f.create_dataset("index", data=text, dtype=h5py.string_dtype())
    with pytest.raises(InputError, match="checksum mismatch"):
        SourceDatabase.open(p)


def test_same_inputs_same_checksum_and_failed_writes_leave_nothing(db_file, tmp_path):
    _, _, checksum = db_file
    assert write_database(tmp_path / "again.h5", _records(), {"note": "test"}) == checksum
    assert write_database(tmp_path / "other.h5", _records(seed=1), {"note": "test"}) != checksum
    out = tmp_path / "failed.h5"
    with pytest.raises(RuntimeError):
        with DatabaseWriter(out, {}) as w:
            w.add(_records()[0])
            raise RuntimeError("crash mid-build")
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".failed")]
    with pytest.raises(ValueError, match="duplicate"):
        with DatabaseWriter(tmp_path / "dup.h5", {}) as w:
            r = _records()[0]
            w.add(r)
            w.add(r)

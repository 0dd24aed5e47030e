"""The inference API (models.fitting.Fitter) and the database record of model files, on a small
untrained model over a 3-source procedural database whose ids the default database lacks (seed 500).

Known answers: the reported fit figures are recomputed with a KD-tree from the database geometry and
the returned boxes; a batch fits each object as it fits alone; the record names its database and a
run with ``--model`` and no ``--db`` uses that database, not the default one."""
from __future__ import annotations

import dataclasses
import importlib.util
import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from scipy.spatial import cKDTree

from scan2cad_jrd.database.default import default_database
from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.objects import canonicalize
from scan2cad_jrd.geometry.direct_optimization import DOConfig
from scan2cad_jrd.io.atomic import atomic_path
from scan2cad_jrd.models.database_record import (DatabaseRecord, file_record, open_recorded_database,
                                                 procedural_record, record_from_metadata, record_of_database)
from scan2cad_jrd.models.deformation import DeformationConfig, n_parts_of
from scan2cad_jrd.frontend.yaw import YawConfig, candidate_points, yaw_hypotheses
from scan2cad_jrd.geometry.resample import resample
from scan2cad_jrd.models.faiss_index import FaissIndex
from scan2cad_jrd.models.fitting import (FitObject, Fitter, FittingConfig, ModelFitScorer, allowed_sources, object_targets,
                                        retrieve_top, with_approximate_index)
from scan2cad_jrd.models.inference import (IMAGE_CHUNK, NETWORK_CHUNK_POINTS, SourceEmbeddings, SourceIndex, deform,
                                          network_chunk, retrieve)
from scan2cad_jrd.models.joint_model import JointModel, RetrievalConfig, read_database_record, save_joint_model
from scan2cad_jrd.models.loading import load_model
from scan2cad_jrd.models.test_time_fit import TestTimeFitConfig
from scan2cad_jrd.pipeline.executors import SerialExecutor
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch
from scan2cad_jrd.synth.scanner import ScannerConfig
from scan2cad_jrd.synth.scenes import generated_source, scan_object
from scan2cad_jrd.testing.large_database import expanded_sources

SEED = 500  # generator seeds the default database (seeds 0..99) does not use


def _small_model(db: SourceDatabase) -> JointModel:
    geoms = db.geometries()
    widths = dict(encoder_widths=(16, 32, 64), encoder_head=(64,))
    with torch.random.fork_rng():
        torch.manual_seed(0)
        rc = RetrievalConfig(dim=32, n_points=256, **widths)
        dc = DeformationConfig(n_parts=n_parts_of(geoms), target_dim=32, source_dim=32, part_dim=8,
                               hidden=(64, 32), **widths)
        return JointModel(rc, dc, db.checksum)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """(model file, database) — the model records its procedural database."""
    tmp = tmp_path_factory.mktemp("fitting")
    db = default_database(tmp / "cache", n_per_category=1, seed=SEED)
    path = save_joint_model(tmp / "small.safetensors", _small_model(db), {"source_ids": json.dumps(db.ids)},
                            database=db)
    return path, db


def _partial_scan(category: str, seed: int, yaw_deg: float, shift) -> np.ndarray:
    """(K, 3) a virtual 2-view partial scan of a generated object, turned and moved (Z up)."""
    src = generated_source(category, seed)
    scan = scan_object(src, 2, ScannerConfig(width=96, height=72), seed=seed, floor=False)
    pts = scan.points[(scan.instance == 0) & ~scan.outlier].astype(np.float64)
    a = np.radians(yaw_deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    return pts @ rot.T + np.asarray(shift, np.float64)


@pytest.fixture(scope="module")
def scans():
    return [_partial_scan("chair", 900, 30.0, [1.0, 2.0, 0.0]), _partial_scan("table", 901, -60.0, [-2.0, 0.5, 0.0])]


def _one_sided_reference(targets: np.ndarray, deformed: np.ndarray) -> float:
    """Mean squared nearest distance targets (N, 3) -> deformed (S, 3), by a KD-tree (float64)."""
    return float(np.mean(cKDTree(deformed.astype(np.float64)).query(targets.astype(np.float64))[0] ** 2))


# ------------------------------------------------------------------------------------------- fitting


def test_fit_figures_match_a_kdtree_recomputation(small, scans):
    path, db = small
    cfg = FittingConfig(k=3, n_points=256, seed=4)
    fitter = Fitter(load_model(path), db, cfg)
    objs = [FitObject.from_points(p, instance=i) for i, p in enumerate(scans)]
    for obj, res in zip(objs, fitter.fit_many(objs)):
        # the pose keeps gravity up and maps the object into a unit-diagonal canonical frame
        canon = obj.canonical_points(res.world_from_object)
        assert np.linalg.norm(np.ptp(canon, axis=0)) == pytest.approx(1.0, rel=1e-9)
        np.testing.assert_allclose(res.world_from_object[2, :3] / np.linalg.norm(res.world_from_object[2, :3]),
                                   [0, 0, 1], atol=1e-9)
        # the assessment marks poor fits (this untrained model makes many) "no good match", category "unknown"
        assert res.match in ("ok", "no good match") and 0.0 <= res.confidence <= 1.0
        shown = res.category if res.match == "ok" else res.source_category
        assert res.source_id in db.ids and shown == db.get(res.source_id).category
        assert (res.category == "unknown") == (res.match == "no good match")
        assert len(res.runners_up) == 2 and res.source_id not in res.runners_up
        samples = _deform_ref(db.geometry(res.source_id), res.part_parameters)
        target = object_targets([canon], [obj.instance], cfg.n_points, cfg.seed)[0]
        assert res.fit["chamfer_scan_to_deformed"] == pytest.approx(_one_sided_reference(target, samples), rel=1e-4,
                                                                    abs=1e-9)
        assert res.fit["yaw_hypotheses"] >= 12 and -180.0 < res.fit["yaw_deg"] <= 180.0


def _deform_ref(geom, params: np.ndarray) -> np.ndarray:
    """(S, 3) deformed samples by the convention c' + h' * u, u = (x - c) / h in the default box
    (a float64 numpy reference of geometry.deform)."""
    d = np.asarray(geom.default_params, np.float64)
    part = geom.sample_part
    u = (geom.samples - d[part, :3]) / d[part, 3:]
    return params[part, :3] + params[part, 3:] * u


def test_a_batch_fits_each_object_as_it_fits_alone(small, scans):
    path, db = small
    fitter = Fitter(load_model(path), db, FittingConfig(k=2, n_points=128))
    objs = [FitObject.from_points(p, instance=7 + i) for i, p in enumerate(scans)]
    both = fitter.fit_many(objs)
    alone = [fitter.fit(o) for o in objs]
    for a, b in zip(both, alone):
        assert a.source_id == b.source_id and a.runners_up == b.runners_up
        np.testing.assert_allclose(a.part_parameters, b.part_parameters, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(a.world_from_object, b.world_from_object)
    # bare points are objects with identity gravity, numbered by their position
    bare = fitter.fit_many(scans)
    ref = fitter.fit_many([FitObject.from_points(p, instance=i) for i, p in enumerate(scans)])
    assert [r.to_json() for r in bare] == [r.to_json() for r in ref]


def test_yaw_scorer_batch_of_all_hypotheses_equals_one_hypothesis_at_a_time(small, scans):
    """Pose is batched: every yaw hypothesis of every object is retrieved and deformed in one
    ``score_many`` call (the networks in chunks of 16). Each score equals the score of that
    hypothesis alone (rtol 1e-5: float32 networks, only the batch size differs), with per-object
    category masks as well, and the top-1 source of each hypothesis is the same."""
    path, db = small
    fitter = Fitter(load_model(path), db, FittingConfig(n_points=128))
    cfg = YawConfig(max_points=300)
    objs = [FitObject.from_points(p, instance=i) for i, p in enumerate(scans)]
    pts = [resample(o.canonical_points(), cfg.max_points, cfg.seed, pad=False) for o in objs]
    cands = np.concatenate([candidate_points(p, yaw_hypotheses(p, cfg)) for p in pts])
    owner = np.concatenate([np.full(len(yaw_hypotheses(p, cfg)), i, np.int64) for i, p in enumerate(pts)])
    assert len(cands) > 16  # more than one network chunk
    for allowed in (None, allowed_sources(fitter.sources, ["chair", None])):
        scorer = ModelFitScorer(fitter.model, fitter.sources, allowed)
        together = scorer.score_many(cands, owner)
        alone = np.array([scorer.score_many(cands[h:h + 1], owner[h:h + 1])[0] for h in range(len(cands))])
        np.testing.assert_allclose(together, alone, rtol=1e-5, atol=1e-9)
        mask = None if allowed is None else allowed[owner]
        ids_all = retrieve_top(fitter.model, fitter.sources, cands, 1, mask)[0]
        ids_one = [retrieve_top(fitter.model, fitter.sources, cands[h:h + 1], 1,
                                None if mask is None else mask[h:h + 1])[0][0, 0] for h in range(len(cands))]
        np.testing.assert_array_equal(ids_all[:, 0], ids_one)
    chair = np.array(fitter.sources.categories) == "chair"
    ids = retrieve_top(fitter.model, fitter.sources, cands, 1, allowed_sources(fitter.sources, ["chair", None])[owner])[0]
    assert chair[ids[owner == 0, 0]].all()


def test_steps_chain_into_fit_many(small, scans):
    """fit_many == pose (yaw search), refine, then the assessment; without yaw it is retrieve_deform
    in the given frame (then the assessment)."""
    path, db = small
    loaded = load_model(path)
    do = DOConfig(steps=15, one_sided=True)
    obj = FitObject.from_points(scans[0], instance=3)
    full = Fitter(loaded, db, FittingConfig(n_points=128, refine=do))
    posed = full.pose([obj])
    refined = full.refine([obj], posed)
    assert [r.to_json() for r in full.fit_many([obj])] == [r.to_json() for r in full.assess([obj], refined)]
    f = refined[0].fit
    assert f["chamfer_scan_to_deformed"] <= f["chamfer_scan_to_deformed_network"] + 1e-12
    assert f["chamfer_scan_to_deformed_network"] == pytest.approx(posed[0].fit["chamfer_scan_to_deformed"], rel=1e-4)
    no_yaw = Fitter(loaded, db, FittingConfig(n_points=128, yaw=None))
    (r,) = no_yaw.fit_many([obj])
    assert r.to_json() == no_yaw.assess([obj], no_yaw.retrieve_deform([obj]))[0].to_json()
    np.testing.assert_array_equal(r.world_from_object, obj.world_from_object)
    assert "yaw_deg" not in r.fit


def test_category_hints_restrict_retrieval(small, scans):
    path, db = small
    fitter = Fitter(load_model(path), db, FittingConfig(k=3, n_points=128, yaw=None))
    for cat in ("chair", "table", "cabinet"):
        (r,) = fitter.retrieve_deform([FitObject.from_points(scans[0], category=cat)])
        assert r.category == cat and r.runners_up == []  # one source per category
    off = Fitter(fitter.model, db, FittingConfig(k=3, n_points=128, yaw=None, use_category_hints=False))
    (r,) = off.retrieve_deform([FitObject.from_points(scans[0], category="cabinet")])
    assert len(r.runners_up) == 2


def test_bad_inputs_are_input_errors(small):
    path, db = small
    fitter = Fitter(load_model(path), db, FittingConfig(n_points=64, yaw=None))
    with pytest.raises(InputError, match="at least 3 points"):
        fitter.fit(np.zeros((2, 3)))
    with pytest.raises(InputError, match="NaN or inf"):
        fitter.fit(np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 1.0]]))
    with pytest.raises(InputError, match="object 0"):
        fitter.fit(np.ones((10, 3)))  # all points coincide: no canonical frame
    with pytest.raises(InputError, match="config.refine"):
        fitter.refine([np.eye(3)], [])
    with pytest.raises(InputError, match="FittingConfig"):
        Fitter(fitter.model, db, {"k": 5})
    assert fitter.fit_many([]) == []


def test_a_database_without_the_models_sources_is_refused_naming_the_model(small, tmp_path):
    path, _ = small
    other = default_database(tmp_path / "cache", n_per_category=1, seed=SEED + 50)
    with pytest.raises(InputError, match="--db") as e:
        Fitter(load_model(path), other)
    assert e.value.path == str(path)


def test_from_files_uses_the_recorded_database(small, monkeypatch, tmp_path):
    path, db = small
    monkeypatch.setenv("SCAN2CAD_CACHE", str(tmp_path / "fresh"))  # the record is rebuilt here
    fitter = Fitter.from_files(path, config=FittingConfig(n_points=64, yaw=None))
    assert fitter.database.checksum == db.checksum and fitter.database.ids == db.ids
    assert fitter.database.path.parent == tmp_path / "fresh" / "databases"


# -------------------------------------------------------------------------------------------- record


def test_record_of_a_database_round_trips_and_names_it(small, tmp_path):
    path, db = small
    rec = record_of_database(db)
    assert rec == procedural_record(1, SEED, ("chair", "table", "cabinet"), db.checksum)
    assert rec.id == f"procedural-chair+table+cabinet-1-seed{SEED}"
    assert DatabaseRecord.from_json(json.loads(json.dumps(rec.to_json()))) == rec
    assert read_database_record(path) == rec
    rebuilt = open_recorded_database(rec, path, tmp_path / "cache")
    assert rebuilt.checksum == db.checksum and rebuilt.ids == db.ids
    with pytest.raises(ValueError, match="unknown database record keys"):
        DatabaseRecord.from_json({**rec.to_json(), "extra": 1})
    with pytest.raises(ValueError, match="kind"):
        DatabaseRecord("x", "", "zip")


def test_file_record_opens_the_file_or_one_beside_the_model(small, tmp_path):
    path, db = small
    moved = tmp_path / "models"
    moved.mkdir()
    copy = moved / "mine.h5"
    copy.write_bytes(db.path.read_bytes())
    rec = file_record(copy, db.checksum)
    assert rec.kind == "file" and rec.id == "mine"
    assert open_recorded_database(rec, path).path == copy
    model = moved / "model.safetensors"
    model.write_bytes(path.read_bytes())
    gone = file_record(tmp_path / "elsewhere" / "mine.h5", db.checksum)
    assert open_recorded_database(gone, model).path == copy  # found beside the model file
    with pytest.raises(InputError, match="pass it as --db") as e:
        open_recorded_database(gone, path)
    assert e.value.path == str(path)


def test_save_records_the_recipe_database_and_old_files_still_load(small, tmp_path):
    path, db = small
    model = load_model(path).model
    recipe = {"data": {"n_per_category": 1, "database_seed": SEED}}
    p = save_joint_model(tmp_path / "trained.safetensors", model,
                         {"source_ids": json.dumps(db.ids), "recipe": json.dumps(recipe)})
    assert read_database_record(p) == record_of_database(db)  # what `scan2cad train` writes
    # a file written before the record existed: the recipe says which database
    state = load_file(str(p))
    meta = {k: v for k, v in load_model(p).metadata.items() if k != "database"}
    old = tmp_path / "old.safetensors"
    with atomic_path(old) as tmp:
        save_file(state, str(tmp), metadata=meta)
    assert record_from_metadata(meta, old) == record_of_database(db)
    bare = {k: v for k, v in meta.items() if k != "recipe"}
    with pytest.raises(InputError, match="does not record the database") as e:
        record_from_metadata(bare, old)
    assert e.value.path == str(old)
    with pytest.raises(InputError, match="unreadable database record"):
        record_from_metadata({**bare, "database": "{not json"}, old)


# --------------------------------------------------------------------------- --model without --db


def _objects_item(folder, points: np.ndarray):
    folder.mkdir(parents=True)
    np.save(folder / "chair.npy", points)
    return folder


def _pipeline(path):
    path.write_text('[pipeline]\nname = "fit_test"\naccepts = ["objects"]\n'
                    'stages = ["read", "instances", "canonicalise", "retrieve_deform", "export"]\n'
                    '[stages.retrieve_deform]\nn_points = 128\n[stages.export]\nfit_samples = 500\nscene = false\n')
    return path


def test_run_with_model_and_no_db_uses_the_recorded_database(small, scans, tmp_path, monkeypatch):
    """Before the record, a run with --model and no --db used the default database, which lacks
    this model's sources (seed 500): the item failed."""
    path, db = small
    monkeypatch.setenv("SCAN2CAD_CACHE", str(tmp_path / "cache"))
    inputs = _objects_item(tmp_path / "in" / "one_objects", scans[0])
    res = run_batch([inputs], tmp_path / "out", pipeline=str(_pipeline(tmp_path / "p.toml")), executor=SerialExecutor(),
                    options=RunOptions(progress=False, resources={"model": path, "database": None}))
    assert res.ok, [s.error for s in res.statuses]
    result = json.loads((tmp_path / "out" / "one_objects" / "result.json").read_text())
    assert result["objects"][0]["source_id"] in db.ids
    # only the recorded database was built, not the default one
    built = sorted(p.name for p in (tmp_path / "cache" / "databases").glob("*.h5"))
    assert built == [db.path.name]
    # the same points through the library give the same result
    canon = canonicalize(scans[0], None, 0.0)
    (lib,) = Fitter(load_model(path), db, FittingConfig(n_points=128, yaw=None)).retrieve_deform(
        [FitObject(scans[0], canon.world_from_canonical, 0)])
    assert result["objects"][0]["source_id"] == lib.source_id


def test_run_with_a_lost_recorded_database_fails_naming_the_model(small, scans, tmp_path):
    path, db = small
    model = tmp_path / "lost.safetensors"
    save_joint_model(model, load_model(path).model, {"source_ids": json.dumps(db.ids)},
                     database=file_record(tmp_path / "gone" / "db.h5", db.checksum))
    inputs = _objects_item(tmp_path / "in" / "one_objects", scans[0])
    res = run_batch([inputs], tmp_path / "out", pipeline=str(_pipeline(tmp_path / "p.toml")), executor=SerialExecutor(),
                    options=RunOptions(progress=False, resources={"model": model, "database": None}))
    err = res.statuses[0].error
    assert err["stage"] == "retrieve_deform" and err["type"] == "InputError"
    assert model.name in err["message"] and "--db" in err["message"] and "db.h5" in err["message"]


def test_test_time_fit_batched_equals_alone_and_records_its_candidates(small, scans):
    """The Fitter's test-time fit: a batch of objects fits each as it fits alone; each result keeps
    its candidates best first (runners-up in the same order); its figure is the KD-tree one-sided
    chamfer of the returned boxes in the returned frame; the frame stays a gravity-aligned similarity."""
    path, db = small
    cfg = FittingConfig(k=3, n_points=256, test_time_fit=TestTimeFitConfig(k=3, steps=12, n_fit_points=128))
    fitter = Fitter(load_model(path), db, cfg)
    objs = [FitObject.from_points(p, np.eye(4), instance=i) for i, p in enumerate(scans)]
    posed = fitter.pose(objs)
    both = fitter.test_time_fit(objs, posed)
    alone = [fitter.test_time_fit([o], [p])[0] for o, p in zip(objs, posed)]
    for obj, a, b in zip(objs, both, alone):
        assert a.source_id == b.source_id and a.runners_up == b.runners_up
        np.testing.assert_allclose(a.part_parameters, b.part_parameters, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(a.world_from_object, b.world_from_object, atol=1e-9)
        scores = [c.score for c in a.candidates]
        # ranked by the fit and the size prior for each candidate's category (TestTimeFitConfig.size_prior_weight)
        keys = [np.log(c.score) + cfg.test_time_fit.size_prior_weight * c.figures["size_d2"] / 2 for c in a.candidates]
        assert len(a.candidates) == 3 and keys == sorted(keys)
        assert a.candidates[0].source_id == a.source_id and a.runners_up == [c.source_id for c in a.candidates[1:]]
        assert a.fit["test_time_score"] == pytest.approx(scores[0])
        m = a.world_from_object
        np.testing.assert_allclose(m[2, :3] / np.linalg.norm(m[2, :3]), [0, 0, 1], atol=1e-9)
        np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3) * np.linalg.norm(m[:3, 0]) ** 2, atol=1e-9)
        canon = obj.canonical_points(a.world_from_object)
        target = object_targets([canon], [obj.instance], cfg.n_points, cfg.seed)[0]
        samples = _deform_ref(db.geometry(a.source_id), a.part_parameters)
        assert a.fit["chamfer_scan_to_deformed"] == pytest.approx(_one_sided_reference(target, samples), rel=1e-3,
                                                                  abs=1e-8)
    # fit_many chains pose, the test-time fit and the assessment
    chained = fitter.fit_many(objs)
    assert [r.to_json() for r in chained] == [r.to_json() for r in fitter.assess(objs, both)]
    with pytest.raises(InputError, match="test_time_fit"):
        Fitter(fitter.model, db, FittingConfig(k=3)).test_time_fit(objs, posed)


def _rank_keys(result, cfg: TestTimeFitConfig) -> dict:
    return {c.source_id: np.log(c.score) + cfg.size_prior_weight * c.figures["size_d2"] / 2 for c in result.candidates}


def test_test_time_fit_that_keeps_the_given_start_is_never_worse_than_the_one_start_fit(small):
    """With ``given_start_margin`` inf the given frame's start always goes on to the full fit beside
    the pre-screen's choice, so every candidate's rank key is at most the one-start fit's (the pairs
    fit as they fit alone). On these two scans the pre-screen alone (margin 0, the rule before)
    moves the best candidate to a start that fits worse than the one-start fit."""
    path, db = small
    base = TestTimeFitConfig(k=3, steps=12, n_fit_points=128)
    one = dataclasses.replace(base, quarter_turns=False, footprint_starts=False)
    keep = dataclasses.replace(base, given_start_margin=float("inf"))
    before = dataclasses.replace(base, given_start_margin=0.0)
    model = load_model(path)
    fitters = {name: Fitter(model, db, FittingConfig(k=3, n_points=256, test_time_fit=c))
               for name, c in (("one", one), ("keep", keep), ("before", before))}
    scans = [_partial_scan("table", 904, 30.0, [0.0, 0.0, 0.0]), _partial_scan("cabinet", 905, 0.0, [1.0, 0.0, 0.0])]
    objs = [FitObject.from_points(p, np.eye(4), instance=i) for i, p in enumerate(scans)]
    posed = fitters["one"].pose(objs)
    got = {name: f.test_time_fit(objs, posed) for name, f in fitters.items()}
    for r_one, r_before in zip(got["one"], got["before"]):
        assert min(_rank_keys(r_before, before).values()) > min(_rank_keys(r_one, one).values()) + 0.05
    for r_one, r_keep in zip(got["one"], got["keep"]):
        k_one, k_keep = _rank_keys(r_one, one), _rank_keys(r_keep, keep)
        assert set(k_one) == set(k_keep)
        for sid in k_one:
            assert k_keep[sid] <= k_one[sid] + 1e-4
        assert min(k_keep.values()) <= min(k_one.values()) + 1e-4
        assert r_keep.fit["test_time_starts"] > 1


def test_prepared_sources_know_their_sizes_in_metres(small):
    """The size statistics' input: each source's extents in its ingest units (canonical extent times
    the normalisation scale its meta records), read by ``SourceDatabase.metas`` without the arrays."""
    path, db = small
    prep = load_model(path).prepared(db)
    metas = db.metas(prep.positions)
    for i, pos in enumerate(prep.positions):
        src = db.get(pos)
        assert metas[i] == src.meta
        v = np.concatenate([p.vertices for p in src.parts])
        np.testing.assert_allclose(prep.extents[i], np.ptp(v, axis=0) * src.meta["normalization"]["scale"], rtol=0.05)
    assert np.all(prep.extents > 0.2) and np.all(prep.extents < 3.0)  # furniture in metres


# ------------------------------------------------------------------------------ approximate retrieval


class _FixedShortlist:
    """A stand-in approximate index: the same candidate list for every target."""

    def __init__(self, ids):
        self.ids = torch.tensor(ids, dtype=torch.int64)

    def candidates(self, emb):
        return self.ids.expand(len(emb), -1)


def test_retrieve_redoes_exactly_the_targets_a_shortlist_leaves_short(small, scans):
    """A shortlist is re-ranked exactly; a target for which it holds fewer than k of its allowed
    sources is searched exactly instead (a rare category must not lose its sources)."""
    path, db = small
    loaded = load_model(path)
    prep = loaded.prepared(db)
    targets = torch.from_numpy(object_targets([o.canonical_points() for o in
                                               [FitObject.from_points(p) for p in scans]], [0, 1], 256, 0))
    exact = retrieve(loaded.model, prep.index, targets, k=2)
    full = dataclasses.replace(prep.index, approximate=_FixedShortlist([2, 1, 0]))
    got = retrieve(loaded.model, full, targets, k=2)
    torch.testing.assert_close(got.ids, exact.ids, rtol=0, atol=0)
    torch.testing.assert_close(got.distance2, exact.distance2, rtol=0, atol=0)
    one = dataclasses.replace(prep.index, approximate=_FixedShortlist([0, -1]))  # too short for k = 2
    torch.testing.assert_close(retrieve(loaded.model, one, targets, k=2).ids, exact.ids, rtol=0, atol=0)
    only = torch.zeros(2, 3, dtype=torch.bool)
    only[:, 0] = True  # one allowed source, in the shortlist: kept, padded
    assert retrieve(loaded.model, one, targets, k=2, allowed=only).ids.tolist() == [[0, -1], [0, -1]]
    only = torch.zeros(2, 3, dtype=torch.bool)
    only[:, 2] = True  # the allowed source is not in the shortlist: searched exactly
    assert retrieve(loaded.model, one, targets, k=2, allowed=only).ids.tolist() == [[2, -1], [2, -1]]


faiss_missing = pytest.mark.skipif(importlib.util.find_spec("faiss") is None,
                                   reason="faiss is not installed (the faiss extra)")


@faiss_missing
def test_fitter_retrieves_through_faiss_from_its_threshold_with_the_exact_results(small, scans):
    path, db = small
    loaded = load_model(path)
    objs = [FitObject.from_points(p, instance=i) for i, p in enumerate(scans)]
    cfg = FittingConfig(k=2, n_points=128, confidence=None)
    exact = Fitter(loaded, db, dataclasses.replace(cfg, approximate_above=None))
    assert exact.sources.index.approximate is None
    assert Fitter(loaded, db, dataclasses.replace(cfg, approximate_above=4)).sources.index.approximate is None
    ann = Fitter(loaded, db, dataclasses.replace(cfg, approximate_above=3))
    assert isinstance(ann.sources.index.approximate, FaissIndex)
    assert loaded.prepared(db).index.approximate is None  # the shared prepared sources are not changed
    assert [r.to_json() for r in ann.fit_many(objs)] == [r.to_json() for r in exact.fit_many(objs)]


@faiss_missing
def test_faiss_recall_at_5_over_4000_sources(small):
    """Over 4,000 sources (3 real + synthesised copies jittered around them), the faiss shortlist
    (default settings) re-ranked exactly finds the exact top-5 of targets near the real sources
    (their own samples turned by up to ±10°): recall@5 >= 0.9 on this seed, and what it finds
    carries the exact distances. An adversarial collection: ~1,333 near-duplicates of each source,
    whose order within a cluster is set by the per-source scales the index's mean weights do not
    see (0.925 here; recall@10 is 1.0 with 540 real sources in bench_retrieval_index.py)."""
    path, db = small
    loaded = load_model(path)
    prep = loaded.prepared(db)
    light = SourceIndex.from_geometries(db.geometries(prep.positions), loaded.model.retrieval_config.n_points,
                                        n_samples=16)  # 16 samples a source: 4,000 copies stay small
    light.attach(SourceEmbeddings(prep.index.centers, prep.index.search_scales, prep.index.vectors))
    big = expanded_sources(prep._replace(index=light), 4000, seed=3)
    cfg = FittingConfig(approximate_above=1000)  # the default index settings (nprobe 16, shortlist 256)
    ann = with_approximate_index(big, cfg).index
    assert isinstance(ann.approximate, FaissIndex)
    yaws = np.radians(np.linspace(-10.0, 10.0, 8))
    rot = np.stack([[[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]] for a in yaws])
    own = prep.index.retrieval_points.numpy().astype(np.float64)
    targets = torch.from_numpy(np.einsum("yij,snj->ysni", rot, own).reshape(-1, own.shape[1], 3).astype(np.float32))
    exact = retrieve(loaded.model, big.index, targets, k=5)
    approx = retrieve(loaded.model, ann, targets, k=5)
    recall = np.mean([len(set(a) & set(e)) / 5 for a, e in zip(approx.ids.tolist(), exact.ids.tolist())])
    assert recall >= 0.9, recall
    same = approx.ids == exact.ids
    torch.testing.assert_close(approx.distance2[same], exact.distance2[same], rtol=0, atol=0)


def test_network_chunks_follow_the_point_budget_and_do_not_change_results(small, scans):
    """Inference runs the point networks on at most NETWORK_CHUNK_POINTS points per pass; retrieval
    and deformation give the same results in chunks of 1, the default and all targets at once."""
    assert network_chunk(torch.zeros(9, 2048, 3)) == NETWORK_CHUNK_POINTS // 2048
    assert network_chunk(torch.zeros(9, 1024, 3)) == NETWORK_CHUNK_POINTS // 1024
    assert network_chunk(torch.zeros(9, 10 * NETWORK_CHUNK_POINTS, 3)) == 1
    assert network_chunk(torch.zeros(9, 3, 64, 64)) == IMAGE_CHUNK and network_chunk(None, 5) == 5
    with pytest.raises(ValueError):
        network_chunk(torch.zeros(9, 64, 3), 0)
    path, db = small
    loaded = load_model(path)
    prep = loaded.prepared(db)
    pts = [resample(FitObject.from_points(p).canonical_points(), 300, 0, pad=False) for p in scans]
    targets = torch.from_numpy(np.concatenate([candidate_points(p, yaw_hypotheses(p, YawConfig())) for p in pts]))
    ids = torch.arange(len(targets)) % len(prep.source_ids)
    ref_r = retrieve(loaded.model, prep.index, targets, k=3, chunk=1)
    ref_d = deform(loaded.model, prep.index, targets, ids, chunk=1)
    for chunk in (None, len(targets)):
        r = retrieve(loaded.model, prep.index, targets, k=3, chunk=chunk)
        torch.testing.assert_close(r.ids, ref_r.ids, rtol=0, atol=0)
        torch.testing.assert_close(r.distance2, ref_r.distance2, rtol=1e-5, atol=1e-7)
        d = deform(loaded.model, prep.index, targets, ids, chunk=chunk)
        torch.testing.assert_close(d.deformed, ref_d.deformed, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(d.params, ref_d.params, rtol=1e-5, atol=1e-6)
    # several sources towards one target: each target encoded once gives the pairs' own results
    owner = torch.arange(3 * len(targets)) % len(targets)
    many = (torch.arange(3 * len(targets)) * 7) % len(prep.source_ids)
    ref_o = deform(loaded.model, prep.index, targets[owner], many, chunk=1)
    for chunk in (1, None):
        d = deform(loaded.model, prep.index, targets, many, chunk=chunk, owner=owner)
        torch.testing.assert_close(d.deformed, ref_o.deformed, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(d.raw, ref_o.raw, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="owner"):
        deform(loaded.model, prep.index, targets, many, owner=owner + len(targets))


def test_category_candidates_are_the_nearest_source_of_each_missing_category(small, scans):
    """With ``category_candidates``, each object's pre-screen also holds the nearest source of every
    category its candidates lack (checked against a retrieval restricted to that one category); the
    full fit still keeps k candidates, and a category hint adds none."""
    path, db = small
    cfg = FittingConfig(k=2, n_points=256, category_diverse=False,
                        test_time_fit=TestTimeFitConfig(k=2, steps=6, n_fit_points=128, category_candidates=True))
    fitter = Fitter(load_model(path), db, cfg)
    objs = [FitObject.from_points(p, np.eye(4), instance=i) for i, p in enumerate(scans)]
    posed = fitter.pose(objs)
    ids = np.array([[fitter.sources.by_id[r.source_id], fitter.sources.by_id[r.runners_up[0]]] for r in posed])
    extra = fitter._category_extras(objs, posed, ids)
    cats = sorted(set(fitter.sources.categories))
    cat_arr = np.array(fitter.sources.categories)
    for t, (o, r) in enumerate(zip(objs, posed)):
        target = object_targets([o.canonical_points(r.world_from_object)], [o.instance], cfg.n_points, cfg.seed)
        have = {cat_arr[j] for j in ids[t]}
        for c, e in zip(cats, extra[t]):
            if c in have:
                assert e == -1
            else:
                ref, _ = retrieve_top(fitter.model, fitter.sources, target, 1, (cat_arr == c)[None])
                assert e == ref[0, 0] and cat_arr[e] == c
    out = fitter.test_time_fit(objs, posed)
    assert all(len(r.candidates) == 2 for r in out)
    hinted = [FitObject.from_points(p, np.eye(4), instance=i, category="chair") for i, p in enumerate(scans)]
    assert (fitter._category_extras(hinted, posed, ids) == -1).all()

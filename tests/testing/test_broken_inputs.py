"""The broken-input corpus: enough distinct kinds, deterministic, and every broken scan file it
writes is refused by the readers with an InputError naming it (or read as a valid cloud where the
case allows one); the pickle trap is never unpickled."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.points import SCAN_SUFFIXES, read_scan
from scan2cad_jrd.testing.broken_inputs import EXPECT_ANY, make_corpus, write_valid_files


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("corpus")
    valid = write_valid_files(folder / "valid", seed=0, photos=False)
    return make_corpus(folder, seed=0, unwritable_dir=None, valid=valid)


def _scan_file_cases(corpus):
    """(case, path) for the cases whose one input is a single scan file the readers take."""
    out = []
    for c in corpus.cases:
        if c.argv[0] != "run" or "--model" in c.argv or "--db" in c.argv or "-p" in c.argv or "--executor" in c.argv:
            continue
        path = Path(c.argv[1])
        if path.parent.name == "inputs" and path.suffix.lower() in SCAN_SUFFIXES and not path.is_dir():
            out.append((c, path))
    return out


def test_corpus_has_many_distinct_kinds(corpus):
    kinds = [c.kind for c in corpus.cases]
    assert len(set(kinds)) == len(kinds) >= 60
    assert all(c.names and c.expect in ("error", "any") and c.note for c in corpus.cases)
    # every case writes into its own output folder
    outs = [c.argv[c.argv.index("-o") + 1] for c in corpus.cases if "-o" in c.argv]
    assert len(set(outs)) == len(outs)


def test_broken_scan_files_give_input_errors(corpus):
    cases = _scan_file_cases(corpus)
    assert len(cases) >= 40
    for case, path in cases:
        try:
            cloud = read_scan(path)
        except InputError as e:
            assert e.path == os.fspath(path) or os.fspath(path) in str(e), (case.kind, str(e))
            continue
        assert case.expect == EXPECT_ANY or case.kind.startswith("points_"), (case.kind, "read without an error")
        assert np.all(np.isfinite(cloud.points)) and len(cloud) >= 1
    assert not corpus.pickle_marker.exists()


def test_corpus_is_deterministic(corpus, tmp_path):
    again = make_corpus(tmp_path, seed=0, unwritable_dir=None, valid=corpus.valid)
    assert [c.kind for c in again.cases] == [c.kind for c in corpus.cases]
    for name in ("bad_ply_byte_flips.ply", "bad_glb_byte_flips.glb", "bad_points_nan_some.ply"):
        assert (tmp_path / "inputs" / name).read_bytes() == (corpus.folder / "inputs" / name).read_bytes()

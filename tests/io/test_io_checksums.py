"""SHA-256 of a file: the standard test vector, a file larger than one read block, unreadable files."""
from __future__ import annotations

import hashlib

import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.checksums import sha256_file


def test_known_answer(tmp_path):
    p = tmp_path / "abc.txt"
    p.write_bytes(b"abc")  # FIPS 180-2 test vector
    assert sha256_file(p) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    (tmp_path / "empty").write_bytes(b"")
    assert sha256_file(tmp_path / "empty") == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"


def test_large_file_matches_hashlib_of_the_whole_content(tmp_path):
    data = bytes(range(256)) * 30000  # 7.3 MiB, many read blocks
    p = tmp_path / "big.bin"
    p.write_bytes(data)
    assert sha256_file(str(p)) == hashlib.sha256(data).hexdigest()


def test_unreadable_file_names_the_file(tmp_path):
    with pytest.raises(InputError, match="missing.bin: cannot read"):
        sha256_file(tmp_path / "missing.bin")
    with pytest.raises(InputError, match="cannot read"):
        sha256_file(tmp_path)  # a folder

"""Fixtures of the database tests."""
from __future__ import annotations

from typing import List

import pytest

from scan2cad_jrd.structures import CADSource, PartMesh
from scan2cad_jrd.testing.shapes import box_chair_parts


@pytest.fixture()
def chair_parts() -> List[PartMesh]:
    return box_chair_parts()


@pytest.fixture()
def chair_source() -> CADSource:
    return CADSource("box_chair", box_chair_parts(), category="chair")

"""End-to-end tests: the model under test (bundled when it exists, else the tiny test model)."""
from __future__ import annotations

import pytest

from scan2cad_jrd.testing.tiny_model import ModelFiles, model_under_test


@pytest.fixture(scope="session")
def model_files(request) -> ModelFiles:
    """``--model``/``--db`` files of the model under test (None for the bundled defaults)."""
    return model_under_test(request.config.cache.mkdir("scan2cad_tiny_model"))

"""Fixtures shared by several test files."""

import pytest


@pytest.fixture(scope="session")
def shared_cache_path(tmp_path_factory):
    """One scene-cache folder for the session: the test files that load the same small scenes share it, so each is
    preprocessed once a session. The suite's other tests keep caches of their own."""
    return tmp_path_factory.getbasetemp() / "scene_cache"


@pytest.fixture
def shared_scene_cache(shared_cache_path, monkeypatch):
    """``GENNBV_CACHE`` set to ``shared_cache_path`` for one test (a file asks for it in its ``pytestmark``)."""
    monkeypatch.setenv("GENNBV_CACHE", str(shared_cache_path))

"""Fixtures shared by several test modules: a run manager with the tolerant overrun policy, a headless browser."""

import pytest

from api_support import TOLERANT
from app.runtime.manager import RunManager
from web_support import chromium


@pytest.fixture()
def manager(tmp_path):
    """A RunManager over tmp_path whose engines never fault on timing (api_support.TOLERANT)."""
    manager = RunManager(tmp_path, policy=TOLERANT)
    yield manager
    manager.close()


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium context per test module (web_support.chromium)."""
    with chromium() as context:
        yield context

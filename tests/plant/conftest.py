"""Shared fixtures for the plant tests."""
from __future__ import annotations

import pytest

from tests.helpers import free_port


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"

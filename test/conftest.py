"""Shared fixtures."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="module")
def ros(node):
    """A DDS client for the module's node (each node test module defines its ``node``)."""
    from ros_helpers import RosClient

    client = RosClient()
    yield client
    client.close()

"""Shared fixtures."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

#: the modules that take longest (``scripts/test --durations=0``, 2026-12-23: seconds of one
#: worker, loaded machine), first. ``--dist loadfile`` hands whole modules to the workers in
#: collection order, so the long ones start first and the short ones fill the end, instead of
#: one worker finishing ``test_swept`` alone while the other idles.
LONGEST_FIRST = (
    "test_rbf.py",              # 114 s
    "test_swept.py",            # 73
    "test_node_bad_input.py",   # 59
    "test_node_lifecycle.py",   # 56
    "test_node_hardening.py",   # 42
    "test_docs_examples.py",    # 32
    "test_cli_node.py",         # 29
    "test_blocked.py",          # 24
    "test_crop.py",             # 22
    "test_reproduce.py",        # 22
    "test_node_interface.py",   # 22
    "test_node_maps.py",        # 21
    "test_package_layout.py",   # 20
    "test_node_chunked_serving.py",  # 20
    "test_node_heading.py",     # 20
    "test_venv_commands.py",    # 19
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every test that starts or talks to a node is ``slow`` too (a node takes seconds to
    start), so ``-m "not slow"`` is the quick subset; and the longest modules run first."""
    for item in items:
        if item.get_closest_marker("ros") and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: modules whole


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

"""Shared fixtures."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

#: the modules that take longest (``scripts/test --durations=0`` on a quiet 2-core machine,
#: 2026-12-23: seconds of one worker), first. ``--dist loadfile`` hands whole modules to the
#: workers in collection order, so the long ones start first and the short ones fill the end,
#: instead of one worker finishing a long module alone while the other idles.
LONGEST_FIRST = (
    "test_rbf.py",                    # 38
    "test_node_lifecycle.py",         # 35
    "test_cli_node.py",               # 31
    "test_swept.py",                  # 27
    "test_node_bad_input.py",         # 23
    "test_node_hardening.py",         # 22
    "test_docs_examples.py",          # 18
    "test_node_maps.py",              # 16
    "test_node_heading.py",           # 16
    "test_shield_node.py",            # 15
    "test_crop.py",                   # 14
    "test_package_layout.py",         # 13
    "test_node_chunked_serving.py",   # 12
    "test_reproduce.py",              # 11
    "test_node_params.py",            # 11
    "test_node_map_sources.py",       # 11
    "test_blocked.py",                # 10
    "test_cache_hardening.py",        # 10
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

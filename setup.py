"""Build script for reach_ros (ROS 2 ament_python package; the repository root is the package root).

Two ways in, one installed layout:

* ``colcon build`` (ament_python) runs ``setup.py install`` with ``--install-scripts`` taken from
  setup.cfg, so the console scripts land in ``<prefix>/lib/reach_ros/``; then ``install_data``
  copies the launchers below to the same place (overwriting the wrappers with an equivalent
  script: same names, same entry points).
* ``pip install .`` ignores setup.cfg's install paths (setuptools does so inside a virtual
  environment, and wheels always put console scripts in ``bin/``), so the launchers, shipped
  as data files, are what make ``<prefix>/lib/reach_ros/reach_node`` exist for ``ros2 run``.
"""

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "reach_ros"
HERE = os.path.dirname(os.path.abspath(__file__))


def _rel_glob(*patterns):
    """Sorted files (not directories) matching patterns relative to this file's directory."""
    found = set()
    for pattern in patterns:
        for path in glob(os.path.join(HERE, pattern)):
            if os.path.isfile(path):
                found.add(os.path.relpath(path, HERE))
    return sorted(found)


def _version():
    """Version from reach_ros/__init__.py without importing the package."""
    with open(os.path.join(HERE, PACKAGE, "__init__.py"), encoding="utf-8") as f:
        for line in f:
            if line.startswith("__version__"):
                return line.split("=", 1)[1].strip().strip("\"'")
    raise RuntimeError("reach_ros/__init__.py has no __version__")


setup(
    name=PACKAGE,
    version=_version(),
    packages=find_packages(exclude=["test", "test.*", "tests", "tests.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        (
            "share/" + PACKAGE + "/config",
            _rel_glob("config/*.yaml", "config/*.yml", "config/*.pgm"),
        ),
        ("share/" + PACKAGE + "/launch", _rel_glob("launch/*.launch.py")),
        (
            "lib/" + PACKAGE,
            [
                "scripts/launchers/reach_node",
                "scripts/launchers/reach_lifecycle_node",
                "scripts/launchers/reach-ros",
                "scripts/launchers/reach_shield",
                "scripts/launchers/reach_lifecycle_shield",
            ],
        ),
    ],
    python_requires=">=3.11",
    install_requires=[
        "numpy>=1.26,<3",
        "scipy>=1.11,<2",
        "highspy>=1.7,<2",
        "PyYAML>=6.0,<7",
        "numba>=0.60,<1",
        # the blocked DP of large sites and its chunked tables (compute.engine)
        "dask>=2024.1",
        "distributed>=2024.1",
        "zarr>=3.0,<4",
    ],
    extras_require={
        "plot": ["matplotlib>=3.8,<4"],
        "bench": ["stormpy>=1.9,<3"],
    },
    zip_safe=False,
    maintainer="reach_ros maintainers",
    maintainer_email="maintainers@reach-ros.invalid",
    description=(
        "Probabilistic reachability, invariance and reach-avoid tables for stochastic systems, "
        "served over ROS 2."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "reach_node = reach_ros.ros.entry:main",
            "reach_lifecycle_node = reach_ros.ros.entry:lifecycle_main",
            "reach-ros = reach_ros.cli:main",
            "reach_shield = reach_ros.ros.shield_entry:main",
            "reach_lifecycle_shield = reach_ros.ros.shield_entry:lifecycle_main",
        ],
    },
)

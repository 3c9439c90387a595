"""The Python examples of README.md and docs/*.md run as written.

Every fenced ``python`` block is extracted and run in a fresh interpreter (so that an abort at
exit shows as one), from a directory where ``config/`` is the repository's and ``out/`` is
empty, next to one ``reach_node`` on ``config/paper_room.yaml`` under its default name
``/reach_node``, as the examples assume (the test process's own ROS domain keeps it apart from
other runs). A block that cannot run here says so in the line before it:
``<!-- not runnable: <reason> -->``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from ros_helpers import REPO, wait_ready

from reach_ros.experiments.node_process import NodeProcess

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
#: a line of its own, right before the block
NOT_RUNNABLE = re.compile(r"^\s*<!--\s*not runnable:\s*(?P<reason>\S.*?)\s*-->\s*$")
RUN_TIMEOUT = 180.0

pytestmark = pytest.mark.ros


@dataclass(frozen=True)
class Block:
    """A fenced ``python`` block: where it is, its code, and the reason it is not run (if
    the document marks it)."""

    path: Path
    line: int
    code: str
    not_runnable: str | None

    @property
    def name(self) -> str:
        return f"{self.path.relative_to(REPO)}:{self.line}"


def python_blocks(path: Path) -> list[Block]:
    """The fenced ``python`` blocks of a Markdown file, in order."""
    blocks, lines = [], path.read_text().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].strip() == "```python":
            start, code = i + 1, []
            i += 1
            while i < len(lines) and lines[i].strip() != "```":
                code.append(lines[i])
                i += 1
            before = next((ln for ln in reversed(lines[:start - 1]) if ln.strip()), "")
            mark = NOT_RUNNABLE.match(before)
            blocks.append(Block(path, start, "\n".join(code) + "\n",
                                mark.group("reason") if mark else None))
        i += 1
    return blocks


BLOCKS = [b for doc in DOCS for b in python_blocks(doc)]


@pytest.fixture(scope="module")
def paper_node(tmp_path_factory):
    """``reach_node`` on the shipped paper room under its default name ``/reach_node`` (not in
    the test namespace: the examples name it), its cache in a temporary directory."""
    tmp = tmp_path_factory.mktemp("docs_node")
    proc = NodeProcess(REPO / "config" / "paper_room.yaml", tmp / "node.log",
                       "-p", f"cache_dir:={tmp / 'cache'}", namespace="/", cwd=REPO)
    try:
        wait_ready(proc)
        yield proc
    finally:
        proc.stop()


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    """A directory whose ``config`` is the repository's, so that outputs stay out of it."""
    (tmp_path / "config").symlink_to(REPO / "config")
    return tmp_path


def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                          text=True, timeout=RUN_TIMEOUT, env=dict(os.environ))


def test_the_documents_have_python_examples_to_run() -> None:
    names = {b.path.name for b in BLOCKS}
    assert {"README.md", "node.md"} <= names
    assert sum(b.not_runnable is None for b in BLOCKS) >= 3


@pytest.mark.slow
@pytest.mark.parametrize("block", BLOCKS, ids=[b.name for b in BLOCKS])
def test_python_example_runs_as_written(block: Block, paper_node, workdir: Path) -> None:
    if block.not_runnable is not None:
        pytest.skip(f"{block.name}: marked not runnable: {block.not_runnable}")
    res = _run(block.code, workdir)
    assert res.returncode == 0, f"{block.name} exited {res.returncode}:\n{res.stderr[-3000:]}"


@pytest.mark.slow
def test_unclosed_client_exits_cleanly(paper_node, workdir: Path) -> None:
    """``ReachClient().parameter(...)`` (the form docs/node.md shows) and a client still open at
    exit neither abort the interpreter nor hang it."""
    code = ("from reach_ros.client import ReachClient\n"
            "kept = ReachClient()\n"
            "print(ReachClient().parameter('threshold'))\n"
            "print(kept.parameter('threshold'))\n")
    res = _run(code, workdir)
    assert res.returncode == 0, f"exited {res.returncode}:\n{res.stderr[-3000:]}"
    assert res.stdout.split() == ["0.9", "0.9"]
    assert "terminate called" not in res.stderr


@pytest.mark.slow
def test_status_and_log_say_the_cells_solved_and_the_engine(paper_node, workdir: Path) -> None:
    """README's ``reach-ros status`` shows, per problem, the cells the solve worked on (the
    paper room's continue set spans its grid: no crop) and the engine the rule chose."""
    res = subprocess.run([sys.executable, "-m", "reach_ros.cli", "status"], cwd=workdir,
                         capture_output=True, text=True, timeout=RUN_TIMEOUT)
    assert res.returncode == 0, res.stderr
    assert re.search(r"reach_avoid_max\.solved_on\s+the whole grid \(2,500 cells\)", res.stdout)
    assert re.search(r"reach_avoid_max\.engine\s+memory", res.stdout)
    assert re.search(r"computing reach_avoid_max \(dp, N = 100, on the whole grid \(2,500 "
                     r"cells\); memory engine: auto: ", paper_node.log())

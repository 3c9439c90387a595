"""The hardening campaign of issue 22, rerun against the real node; every answer checked.

    python -m reach_ros.experiments.campaign [--quick] [--phases a,b,c,d,e,f] [--json FILE]
    reach-ros bench --suite campaign [--quick]

Nodes run as subprocesses (``python -m reach_ros.ros.node``, :mod:`.node_process`) on the small
configuration :data:`.node_process.SMALL`, in a ROS domain id and namespace of this run, with
LOCALHOST discovery. Every answer is compared exactly with the one computed in this process
from tables solved offline on the same configuration (:mod:`.campaign_check`). Phases:

a. ``clients``: 1, 8 and 32 concurrent clients (each its own service clients) send mixed
   queries (plans with and without deadlines, ``query_map`` of both layers at random horizons
   and thresholds, ``get_risk_map``, ``get_safe_set``, the ``values`` topic): answers checked,
   wrong, lost (no response within ``--timeout``).
b. ``bad_input``: NaN / inf / 1e308 poses and orientations, off-map and in-wall starts, foreign
   frames, deadlines before the start, past N, 1 ns short and past int32; hostile and random
   ``map_url`` strings (path traversal, ``file://``); malformed ``set_map`` maps (a one-cell
   map at 0.005 m, rotated and non-unit origins, non-finite fields, a size beyond
   ``max_cells``). Each must get its defined answer, a correct query right after it, no
   recompute started, and the node's VmRSS / VmHWM (``/proc/<pid>/status``) before and after.
c. ``blocked``: ``compute.engine: blocked`` serving the same interface (maps on request
   included, issue 22 item 1), checked against the in-memory tables rounded as chunked tables
   store them (exactly: the campaign's grids stay within the CSR backend's 4,096 cells, where
   both engines give identical numbers, docs/design.md, "Identical numbers").
d. ``kills``: kill -9 the node at random moments while it computes and writes its ``.npz``
   (memory engine) or ``.zarr`` (blocked engine) tables, restart it on that cache and check
   its answers; counted: kills, restarts that loaded from the cache or recomputed.
e. ``corrupt``: truncate, flip bytes of or delete cached files (whole ``.npz`` tables, the
   files of ``.zarr`` stores) between restarts; each restart must recompute or serve right
   answers.
f. ``storms``: ``set_map`` (two maps), ``recompute`` and parameter changes (``threshold``,
   ``default_horizon``) fired while clients query; an answer that equals none of the states
   the node can pass through is *torn*; after the storm the final state is checked strictly.

Prints the summary as JSON and a markdown table (docs/node.md, "Hardening campaign").
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from nav_msgs.srv import GetMap, GetPlan, LoadMap, SetMap  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float32MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ..ros.convert import occupancy_from_msg  # noqa: E402
from ..ros.server import service_qos  # noqa: E402
from ..ros.spinner import SpinningNode  # noqa: E402
from .campaign_check import Ask, Reference, Settings, answer, expected, matches  # noqa: E402
from .node_process import NAMESPACE, NodeProcess, small_params, start_node, wait_ready  # noqa: E402

__all__ = ["PHASES", "Tally", "main", "run_campaign"]

NODE = f"{NAMESPACE}/reach_node"
PHASES = ("a", "b", "c", "d", "e", "f")
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: the blocked engine's settings (table.keep_horizons: V of only these horizons is stored)
KEPT = [0, 3, 5, 7]
BLOCKED = {"compute": {"engine": "blocked", "block": 10},
           "table": {"chunk": 8, "keep_horizons": KEPT}}
#: how long a node may take to start and compute its tables
READY_S = 90.0
#: the clients' QoS: a deep response history, so that a burst's answers to the other clients
#: (every client of a service reads them all) do not push out their own (docs/node.md, "Bursts")
RESPONSES = service_qos(1000)
_SERVICES = {"plan": (GetPlan, "get_plan"), "query": (LoadMap, "query_map"),
             "risk_map": (GetMap, "get_risk_map"), "safe_set": (GetMap, "get_safe_set")}


@dataclass
class Tally:
    """Answers of one phase: checked (compared with the offline reference), wrong (not equal
    to it; under a storm: torn, equal to no state), lost (no response in time), and the first
    few wrong ones described."""

    checked: int = 0
    wrong: int = 0
    lost: int = 0
    examples: list[str] = field(default_factory=list)
    lost_examples: list[str] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def record(self, ok: bool | None, what: str = "") -> None:
        """One answer: ``ok`` True (right), False (wrong), None (lost)."""
        with self._lock:
            if ok is None:
                self.lost += 1
                if len(self.lost_examples) < 5:
                    self.lost_examples.append(what[:300])
                return
            self.checked += 1
            if not ok:
                self.wrong += 1
                if len(self.examples) < 5:
                    self.examples.append(what[:900])

    def merge(self, other: Tally, prefix: str = "") -> None:
        """Add ``other``'s counts (its examples prefixed) to this tally."""
        with self._lock:
            self.checked += other.checked
            self.wrong += other.wrong
            self.lost += other.lost
            self.examples += [prefix + e for e in other.examples][: 5 - len(self.examples)]
            self.lost_examples += [prefix + e for e in other.lost_examples][
                : 5 - len(self.lost_examples)]

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"checked": self.checked, "wrong": self.wrong, "lost": self.lost}
        if self.examples:
            out["wrong_examples"] = self.examples
        if self.lost_examples:
            out["lost_examples"] = self.lost_examples
        return out


# -- talking to the node ----------------------------------------------------------------------
def request(ask: Ask, step_ns: int) -> Any:
    """The service request of ``ask``."""
    if ask.kind == "plan":
        req = GetPlan.Request()
        req.start.header.frame_id = ask.frame
        req.start.pose.position.x, req.start.pose.position.y = ask.x, ask.y
        o = req.start.pose.orientation
        o.x, o.y, o.z, o.w = ask.orientation
        req.start.header.stamp.sec, req.start.header.stamp.nanosec = divmod(ask.start_ns, 10**9)
        req.goal.header.stamp.sec, req.goal.header.stamp.nanosec = divmod(ask.goal_ns(step_ns),
                                                                          10**9)
        return req
    if ask.kind == "query":
        return LoadMap.Request(map_url=ask.url)
    return GetMap.Request()


class Asker:
    """One client of the node: its own service clients (DDS readers and writers), on a shared
    :class:`SpinningNode`."""

    def __init__(self, ros: SpinningNode, problems: list[str], step_ns: int,
                 timeout: float):
        self.ros, self.step_ns, self.timeout = ros, step_ns, timeout
        self.clients = {}
        for problem in problems:
            for kind, (srv, suffix) in _SERVICES.items():
                name = f"{NODE}/{problem}/{suffix}"
                self.clients[kind, problem] = ros.node.create_client(srv, name,
                                                                     qos_profile=RESPONSES)

    def wait(self, timeout: float = READY_S) -> None:
        """Wait until every service answers a probe (not counted). ``wait_for_service`` alone
        is not enough after a kill -9: the killed node's endpoints stay in DDS discovery for
        a lease, satisfy it, and the first request can go out before the new node's reader
        is matched, to be lost."""
        deadline = time.monotonic() + timeout
        for (kind, _), client in self.clients.items():
            if not client.wait_for_service(timeout_sec=timeout):
                raise RuntimeError(f"{client.srv_name} not available within {timeout} s")
            probe = request(Ask(kind, ""), self.step_ns) if kind != "query" else \
                LoadMap.Request(map_url="risk")
            while True:
                try:
                    self.ros.call_client(client, probe, 2.0)
                    break
                except TimeoutError:
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"{client.srv_name} answers no probe within "
                                           f"{timeout} s") from None

    def ask(self, ask: Ask) -> tuple | None:
        """The node's answer to ``ask`` (:func:`.campaign_check.answer`), None when lost."""
        client = self.clients[ask.kind, ask.problem]
        try:
            response = self.ros.call_client(client, request(ask, self.step_ns), self.timeout)
        except TimeoutError:
            return None
        return answer(ask, response)

    def close(self) -> None:
        for client in self.clients.values():
            self.ros.node.destroy_client(client)


def latest_message(ros: SpinningNode, msg_type: type, topic: str, timeout: float,
                   predicate=None, qos: QoSProfile | int = LATCHED) -> Any | None:
    """The first message on ``topic`` (a fresh subscription) that satisfies ``predicate``."""
    return ros.first_message(msg_type, topic, timeout, predicate, qos)


def check_values(ros: SpinningNode, states: list[tuple[Reference, Settings]], tally: Tally,
                 timeout: float) -> None:
    """The latched ``values`` topic of each problem, every cell."""
    ref = states[0][0]
    for problem in ref.tables:
        ask = Ask("values", problem)
        msg = latest_message(ros, Float32MultiArray, f"{NODE}/{problem}/values", timeout)
        got = None if msg is None else answer(ask, msg)
        tally.record(None if got is None else matches(got, ask, states), f"values {problem}")


def handler_errors(ros: SpinningNode, timeout: float = 30.0) -> int | None:
    """``handler_errors`` of the node's latest /diagnostics status (None: none came)."""
    msg = latest_message(ros, DiagnosticArray, "/diagnostics", timeout,
                         lambda m: any(s.hardware_id == NODE for s in m.status), qos=10)
    if msg is None:
        return None
    status = next(s for s in msg.status if s.hardware_id == NODE)
    values = {kv.key: kv.value for kv in status.values}
    return int(values.get("handler_errors", "-1"))


def memory(pid: int) -> dict[str, float]:
    """VmRSS and VmHWM of process ``pid`` in MiB (``/proc/<pid>/status``)."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = round(int(rest.split()[0]) / 1024, 1)
    except OSError:
        pass
    return out


def mixed_asks(ref: Reference, n: int, rng: np.random.Generator) -> list[Ask]:
    """``n`` well-formed questions of every kind, on random free starts and horizons."""
    problems = list(ref.tables)
    asks = []
    for i in range(n):
        problem = problems[i % len(problems)]
        r = rng.random()
        if r < 0.5:
            (x, y), = ref.free_starts(problem, 1, rng)
            h = None if rng.random() < 0.25 else int(rng.integers(0, ref.horizon + 1))
            start = int(rng.integers(1, 10**6)) * 10**9 + int(rng.integers(0, 10**9))
            asks.append(Ask("plan", problem, x, y, h, start, frame=rng.choice(["", ref.frame])))
        elif r < 0.8:
            h = int(rng.integers(0, ref.horizon + 1))
            p = float(np.round(rng.uniform(0.0, 1.0), 3))
            url = rng.choice([f"risk?horizon={h}", f"safe_set?p={p}&horizon={h}",
                              f"risk_map?horizon={h}", f"safe_set?horizon={h}", "risk",
                              f"safe_set?p={p}"])
            asks.append(Ask("query", problem, url=str(url)))
        else:
            asks.append(Ask("risk_map" if r < 0.9 else "safe_set", problem))
    return asks


def hammer(ros: SpinningNode, ref: Reference, n_clients: int, asks: list[Ask],
           states: list[tuple[Reference, Settings]], tally: Tally, timeout: float,
           stop: threading.Event | None = None, changed: list[int] | None = None) -> None:
    """``n_clients`` concurrent clients share ``asks`` (each its own service clients); every
    answer is checked against ``states``. With ``stop``, the clients go round ``asks`` until
    it is set; ``changed`` counts answers that differ from the first state's."""
    askers = [Asker(ros, list(ref.tables), ref.step_ns, timeout) for _ in range(n_clients)]
    for asker in askers:
        asker.wait()

    def work(k: int) -> None:
        mine = asks[k::n_clients] or asks[:1]
        i = 0
        while True:
            if stop is None and i >= len(mine):
                return
            if stop is not None and stop.is_set():
                return
            ask = mine[i % len(mine)]
            i += 1
            got = askers[k].ask(ask)
            if got is None:
                tally.record(None, f"{ask.kind} {ask.problem} at {time.monotonic():.1f}")
                continue
            ok = matches(got, ask, states)
            tally.record(ok, f"{ask}: got {str(got)[:120]}")
            if changed is not None and ok and got != expected(ask, *states[0]):
                with tally._lock:
                    changed[0] += 1

    threads = [threading.Thread(target=work, args=(k,), daemon=True) for k in range(n_clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for asker in askers:
        asker.close()


# -- maps sent to set_map ---------------------------------------------------------------------
def grid_msg(width: int, height: int, data: list[int] | None = None, resolution: float = 1.0,
             frame: str = "map", origin: tuple[float, float] = (0.0, 0.0),
             orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
             ) -> OccupancyGrid:
    """A nav_msgs/OccupancyGrid (``data`` default: all free)."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.width, msg.info.height, msg.info.resolution = width, height, resolution
    msg.info.origin.position.x, msg.info.origin.position.y = origin
    o = msg.info.origin.orientation
    o.x, o.y, o.z, o.w = orientation
    msg.data = [0] * (width * height) if data is None else data
    return msg


def wall_map(column: int, rows: range, size: int = 20) -> OccupancyGrid:
    """A ``size`` x ``size`` map at 1 m with one wall ``column`` over ``rows``."""
    data = np.zeros((size, size), np.int8)
    data[rows.start:rows.stop, column] = 100
    return grid_msg(size, size, data.ravel().tolist())


def set_map(ros: SpinningNode, msg: OccupancyGrid, timeout: float) -> bool | None:
    """``set_map``'s success, None when no answer came."""
    try:
        return bool(ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=msg), timeout)
                    .success)
    except TimeoutError:
        return None


def set_parameter(ros: SpinningNode, name: str, value: Any, timeout: float) -> bool | None:
    req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    try:
        return bool(ros.call(SetParameters, f"{NODE}/set_parameters", req, timeout)
                    .results[0].successful)
    except TimeoutError:
        return None


# -- the phases -------------------------------------------------------------------------------
@dataclass
class Run:
    """What the phases share: scale, randomness, a scratch directory, the client node."""

    quick: bool
    timeout: float
    rng: np.random.Generator
    tmp: Path
    ros: SpinningNode

    def node(self, name: str, params: dict, cache: Path | None = None) -> NodeProcess:
        """A node on ``params`` (its cache in ``cache``), ready to serve."""
        proc = self.spawn(name, params, cache)
        proc.wait_for_log(r"tables ready: generation", timeout=READY_S)
        return proc

    def spawn(self, name: str, params: dict, cache: Path | None = None) -> NodeProcess:
        d = self.tmp / name
        d.mkdir(exist_ok=True)
        params = {**params, "cache_dir": str(cache or d / "cache")}
        return start_node(d, params, name=name)


def _stop(proc: NodeProcess) -> int:
    return proc.stop(signal.SIGINT)


def phase_clients(run: Run, proc: NodeProcess, ref: Reference) -> dict:
    """a. 1, 8 and 32 concurrent clients of mixed queries."""
    settings = Settings(ref.config["default_horizon"], ref.config["threshold"])
    states = [(ref, settings)]
    out = {}
    per_level = 120 if run.quick else 1500
    for n in (1, 8, 32):
        tally = Tally()
        t0 = time.perf_counter()
        hammer(run.ros, ref, n, mixed_asks(ref, max(per_level, 4 * n), run.rng), states,
               tally, run.timeout)
        check_values(run.ros, states, tally, run.timeout)
        out[f"clients_{n}"] = {**tally.summary(), "seconds": round(time.perf_counter() - t0, 1)}
    out["handler_errors"] = handler_errors(run.ros)
    return out


def bad_plans(ref: Reference, rng: np.random.Generator) -> list[Ask]:
    """Hostile plan requests (most must be refused with an empty plan; a bad orientation on an
    (x, y) table is ignored, so it gets the ordinary plan)."""
    p = next(iter(ref.tables))
    (x, y), = ref.free_starts(p, 1, rng)
    s = 10**12
    asks = [Ask("plan", p, bx, by) for bx, by in (
        (math.nan, y), (x, math.nan), (math.inf, y), (x, -math.inf), (1e308, y), (x, -1e308),
        (5e-324, y), (-0.1, y), (x, 20.0), (25.0, 5.0), (8.5, 5.5))]
    asks += [Ask("plan", p, x, y, orientation=q) for q in (
        (math.nan, 0.0, 0.0, 1.0), (0.0, 0.0, math.inf, 1.0), (0.0, 0.0, 1e308, 1e308),
        (0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]
    asks += [Ask("plan", p, x, y, frame=f) for f in ("odom", "../../etc/passwd", "map ",
                                                     "\u00e9" * 300)]
    asks += [Ask("plan", p, x, y, h, s, short) for h, short in (
        (ref.horizon + 1, 0), (-1, 0), (ref.horizon, 1), (1, 1), (0, 0), (1, 0))]
    # no deadline: default_horizon steps from a start 5 s before the largest int32 second
    asks += [Ask("plan", p, x, y, None, (2**31 - 5) * 10**9)]
    return asks


HOSTILE_URLS = [
    "risk?yaw=1e308", "risk?horizon=1e308", "risk?horizon=99999999999999999999",
    "safe_set?p=1e308", "safe_set?p=nan", "safe_set?p=-0", "safe_set?p=inf", "risk?horizon= 3",
    "../../etc/passwd", "file:///etc/passwd", "risk/../../../etc/shadow", "risk?file=/etc/x",
    "risk?horizon=3&horizon=3", "risk?&", "risk?=", "?", "", " risk ", "RISK", "risk%00",
    "risk?bound=lower", "risk?bound=upper", "risk?heading=best", "safe_set?p=0.5&bound=nominal",
    "risk?" + "a=1&" * 2000, "x" * 100_000, "%2e%2e%2f%2e%2e%2fetc%2fpasswd", "risk?horizon=-0",
]
_URL_PIECES = ["risk", "risk_map", "safe_set", "values", "?", "&", "=", "horizon", "p", "yaw",
               "bound", "heading", "lower", "nan", "inf", "-", "1e308", "0", "7", "20", "0.5",
               "../", "file://", "/etc/passwd", "%00", " ", "\u2603", "'", ";", "#"]


def random_urls(n: int, rng: np.random.Generator) -> list[str]:
    """``n`` random map_url strings built from layer names, arguments and hostile pieces."""
    return ["".join(rng.choice(_URL_PIECES, size=int(rng.integers(1, 9)))) for _ in range(n)]


def bad_maps() -> list[tuple[str, OccupancyGrid]]:
    """Maps ``set_map`` must refuse (issue 22 items 2, 6, 8 and the malformed kinds)."""
    half = math.sqrt(0.5)
    return [
        ("one cell at 0.005 m", grid_msg(1, 1, [0], 0.005)),
        ("mirrored origin (1, 0, 0, 0)", grid_msg(20, 20, orientation=(1.0, 0.0, 0.0, 0.0))),
        ("roll pi/2", grid_msg(20, 20, orientation=(half, 0.0, 0.0, half))),
        ("yaw pi/2", grid_msg(20, 20, orientation=(0.0, 0.0, half, half))),
        ("zero quaternion", grid_msg(20, 20, orientation=(0.0, 0.0, 0.0, 0.0))),
        ("NaN quaternion", grid_msg(20, 20, orientation=(0.0, 0.0, 0.0, math.nan))),
        ("NaN resolution", grid_msg(20, 20, resolution=math.nan)),
        ("inf resolution", grid_msg(20, 20, resolution=math.inf)),
        ("zero resolution", grid_msg(20, 20, resolution=0.0)),
        ("negative resolution", grid_msg(20, 20, resolution=-1.0)),
        ("1e-300 resolution", grid_msg(20, 20, resolution=1e-300)),
        ("NaN origin", grid_msg(20, 20, origin=(math.nan, 0.0))),
        ("inf origin", grid_msg(20, 20, origin=(0.0, math.inf))),
        ("1e308 origin", grid_msg(20, 20, origin=(1e308, -1e308))),
        ("data shorter", grid_msg(20, 20, [0] * 399)),
        ("beyond max_cells", grid_msg(100_000, 100_000, [0] * 16)),
        ("wrong frame", grid_msg(20, 20, frame="odom")),
        ("all unknown", grid_msg(20, 20, [-1] * 400)),
        ("all occupied", grid_msg(20, 20, [100] * 400)),
        ("off the grid", grid_msg(20, 20, origin=(100.0, 100.0))),
        ("empty", grid_msg(0, 0, [])),
    ]


def phase_bad_input(run: Run, proc: NodeProcess, ref: Reference) -> dict:
    """b. Hostile requests and maps: each its defined answer, then a correct query."""
    settings = Settings(ref.config["default_horizon"], ref.config["threshold"])
    states = [(ref, settings)]
    asker = Asker(run.ros, list(ref.tables), ref.step_ns, run.timeout)
    asker.wait()
    before = memory(proc.proc.pid)
    ready_lines = proc.count(r"tables ready: generation")
    bad, after_ok = Tally(), Tally()
    good = mixed_asks(ref, 64, run.rng)
    n_random = 60 if run.quick else 300
    asks = bad_plans(ref, run.rng)
    for problem in ref.tables:
        asks += [Ask("query", problem, url=u) for u in HOSTILE_URLS]
    asks += [Ask("query", next(iter(ref.tables)), url=u)
             for u in random_urls(n_random, run.rng)]
    for i, ask in enumerate(asks):
        got = asker.ask(ask)
        bad.record(None if got is None else got == expected(ask, ref, settings),
                   f"{str(ask)[:160]}: got {str(got)[:100]}")
        g = good[i % len(good)]
        got = asker.ask(g)
        after_ok.record(None if got is None else matches(got, g, states), f"{g} after {ask}")
    maps = {"sent": 0, "refused": 0, "accepted": 0, "lost": 0, "accepted_names": []}
    for name, msg in bad_maps():
        maps["sent"] += 1
        ok = set_map(run.ros, msg, 60.0)
        key = "lost" if ok is None else "accepted" if ok else "refused"
        maps[key] += 1
        if ok:
            maps["accepted_names"].append(name)
        g = good[maps["sent"] % len(good)]
        got = asker.ask(g)
        after_ok.record(None if got is None else matches(got, g, states), f"{g} after {name}")
    asker.close()
    after = memory(proc.proc.pid)
    return {"requests": {**bad.summary(), "cases": len(asks)}, "maps": maps,
            "correct_query_after_each": after_ok.summary(),
            "recomputes_started": proc.count(r"tables ready: generation") - ready_lines,
            "rss_mib_before": before, "rss_mib_after": after,
            "handler_errors": handler_errors(run.ros)}


def phase_blocked(run: Run) -> dict:
    """c. The blocked engine behind the same interface, against the in-memory reference."""
    params = small_params(run.tmp, **BLOCKED)
    proc = run.node("blocked", params)
    try:
        ref = Reference(params, chunked=True, kept=KEPT)
        states = [(ref, Settings(ref.config["default_horizon"], ref.config["threshold"]))]
        tally = Tally()
        hammer(run.ros, ref, 8, mixed_asks(ref, 200 if run.quick else 2000, run.rng), states,
               tally, run.timeout)
        check_values(run.ros, states, tally, run.timeout)
        out = {**tally.summary(), "handler_errors": handler_errors(run.ros),
               "rss_mib": memory(proc.proc.pid)}
    finally:
        out_rc = _stop(proc)
    out["exit_status"] = out_rc
    return out


def _sources(proc: NodeProcess) -> list[str]:
    """Where the served tables came from ("cache" / "computed"), off the ready line."""
    import re

    m = re.findall(r"tables ready: generation \d+ \([^;]*; ([^)]*)\)", proc.log())
    return [part.split()[-1] for part in m[-1].split(", ")] if m else []


def check_batch(run: Run, ref: Reference, n: int) -> Tally:
    """``n`` mixed questions from 4 clients and the values topics, checked strictly."""
    tally = Tally()
    states = [(ref, Settings(ref.config["default_horizon"], ref.config["threshold"]))]
    hammer(run.ros, ref, 4, mixed_asks(ref, n, run.rng), states, tally, run.timeout)
    check_values(run.ros, states, tally, run.timeout)
    return tally


def _engines(run: Run) -> list[tuple[str, dict, Reference]]:
    """The two cache formats, the parameters that write them and their references: the small
    room at 0.5 m (1,600 cells: within the CSR backend's 4,096, where the blocked engine's
    numbers equal the in-memory DP's exactly, docs/design.md, "Identical numbers"; above it an
    FFT's round-off depends on its tiling, and values agree only to ~1e-14)."""
    fine = {"grid": {"origin": [0, 0], "size": [20, 20], "resolution": 0.5}}
    out = []
    for fmt, changes in (("npz", fine), ("zarr", {**fine, **BLOCKED})):
        params = small_params(run.tmp, **changes)
        chunked = fmt == "zarr"
        out.append((fmt, params, Reference(params, chunked=chunked,
                                           kept=KEPT if chunked else None)))
    return out


def phase_kills(run: Run) -> dict:
    """d. kill -9 while the tables are computed and written; restart; check."""
    rounds = 2 if run.quick else 8
    out: dict[str, Any] = {}
    for fmt, params, ref in _engines(run):
        cache = run.tmp / f"kills-{fmt}"
        # calibration: from the first "computing" line to "tables ready" on an empty cache
        proc = run.spawn(f"kill-{fmt}-cal", params, cache)
        proc.wait_for_log(r": computing ", timeout=READY_S)
        t0 = time.monotonic()
        wait_ready(proc)
        window = time.monotonic() - t0
        _stop(proc)
        tally, kills, cache_loads, recomputes, leftovers, after_write = Tally(), 0, 0, 0, 0, 0
        for k in range(rounds):
            shutil.rmtree(cache, ignore_errors=True)
            proc = run.spawn(f"kill-{fmt}-{k}", params, cache)
            if k % 2:
                # right after the first or the second table is solved: its .npz is being
                # written (the memory engine stores a table once solved); a .zarr is then
                # published, and the next problem's chunks are starting
                proc.wait_for_log(r": \S+ solved in ", timeout=READY_S, count=1 + (k // 2) % 2)
                time.sleep(float(run.rng.uniform(0.0, 0.02)))
            else:  # anywhere in the computation (chunks of a .zarr are written all along)
                proc.wait_for_log(r": computing ", timeout=READY_S)
                time.sleep(float(run.rng.uniform(0.0, 1.2 * window)))
            proc.proc.kill()
            proc.proc.wait()
            proc.stop()
            kills += 1
            left = sum(1 for _ in cache.iterdir()) if cache.exists() else 0
            leftovers += left
            after_write += left > 0
            proc = run.node(f"kill-{fmt}-{k}-restart", params, cache)
            try:
                src = _sources(proc)
                cache_loads += src.count("cache")
                recomputes += src.count("computed")
                tally.merge(check_batch(run, ref, 40 if run.quick else 120),
                            f"kill {k} (restart ready at {time.monotonic():.1f}): ")
            finally:
                _stop(proc)
        out[fmt] = {"kills": kills, "kill_window_s": round(window, 2),
                    "entries_left_by_kills": leftovers, "kills_after_a_write_began": after_write,
                    "tables_loaded": cache_loads,
                    "tables_recomputed": recomputes, **tally.summary()}
    return out


def _cache_files(cache: Path) -> list[Path]:
    """The cache's table files (a ``.zarr`` store's files one by one), not set-aside ones."""
    files = []
    for entry in sorted(cache.iterdir()):
        if entry.suffix == ".npz" and entry.is_file():
            files.append(entry)
        elif entry.suffix == ".zarr" and entry.is_dir():
            files += sorted(p for p in entry.rglob("*") if p.is_file())
    return files


def corrupt(path: Path, mode: str, rng: np.random.Generator) -> None:
    """Truncate ``path`` at a random length, flip 1-8 random bytes of it, or delete it."""
    if mode == "delete":
        path.unlink()
        return
    data = bytearray(path.read_bytes())
    if mode == "truncate" or not data:
        path.write_bytes(bytes(data[: int(rng.integers(0, max(1, len(data))))]))
        return
    for i in rng.integers(0, len(data), size=int(rng.integers(1, 9))):
        data[i] ^= int(rng.integers(1, 256))
    path.write_bytes(bytes(data))


def phase_corrupt(run: Run) -> dict:
    """e. Corrupt cached files between restarts; each restart recomputes or serves right."""
    rounds = 3 if run.quick else 15
    out: dict[str, Any] = {}
    for fmt, params, ref in _engines(run):
        cache = run.tmp / f"corrupt-{fmt}"
        _stop(run.node(f"corrupt-{fmt}-warm", params, cache))
        tally = Tally()
        modes: dict[str, int] = {"truncate": 0, "flip": 0, "delete": 0}
        loads = recomputes = defective = 0
        for k in range(rounds):
            files = _cache_files(cache)
            if not files:
                break
            target = files[int(run.rng.integers(0, len(files)))]
            mode = str(run.rng.choice(list(modes)))
            corrupt(target, mode, run.rng)
            modes[mode] += 1
            proc = run.node(f"corrupt-{fmt}-{k}", params, cache)
            try:
                src = _sources(proc)
                loads += src.count("cache")
                recomputes += src.count("computed")
                defective += proc.count(r"cache: ignoring")
                part = check_batch(run, ref, 30 if run.quick else 80)
                cache_lines = [line for line in proc.log().splitlines() if "cache:" in line]
                tally.merge(part, f"after {mode} {target.relative_to(cache)} "
                                  f"({' | '.join(cache_lines)[-400:]}): ")
            finally:
                _stop(proc)
        out[fmt] = {"files_corrupted": sum(modes.values()), "modes": modes, "tables_loaded": loads,
                    "tables_recomputed": recomputes, "files_refused": defective,
                    **tally.summary()}
    return out


def phase_storms(run: Run) -> dict:
    """f. set_map / recompute / parameter storms under querying clients: torn answers."""
    params = small_params(run.tmp)
    proc = run.node("storm", params)
    out: dict[str, Any] = {}
    try:
        cfg_ref = Reference(params)
        maps = [wall_map(8, range(0, 12)), wall_map(12, range(6, 20))]
        refs = [cfg_ref] + [Reference(params, occupancy_from_msg(m, cfg_ref.frame))
                            for m in maps]
        dh, thr = cfg_ref.config["default_horizon"], cfg_ref.config["threshold"]
        settings = [Settings(h, p) for h in (dh, 12) for p in (thr, 0.7)]
        states = [(r, s) for r in refs for s in settings]
        tally, changed, stop = Tally(), [0], threading.Event()
        storm = {"set_map": 0, "recompute": 0, "parameters": 0, "lost": 0, "refused": 0}
        storm_ros = SpinningNode("reach_campaign_storm")

        def fire() -> None:
            i = 0
            while not stop.is_set():
                step = i % 6
                if step in (0, 3):
                    ok = set_map(storm_ros, maps[step // 3], run.timeout)
                    storm["set_map"] += 1
                elif step == 1:
                    try:
                        ok = storm_ros.call(Trigger, f"{NODE}/recompute", Trigger.Request(),
                                            run.timeout).success
                    except TimeoutError:
                        ok = None
                    storm["recompute"] += 1
                else:
                    name, values = (("threshold", (0.7, thr)) if step == 2 else
                                    ("default_horizon", (12, dh)))
                    ok = set_parameter(storm_ros, name, values[(i // 6) % 2], run.timeout)
                    storm["parameters"] += 1
                if ok is None:
                    storm["lost"] += 1
                elif not ok:
                    storm["refused"] += 1
                i += 1
                time.sleep(float(run.rng.uniform(0.02, 0.3)))

        duration = 15.0 if run.quick else 90.0
        clients = 4 if run.quick else 16
        stormer = threading.Thread(target=fire, daemon=True)
        timer = threading.Timer(duration, stop.set)
        asks = mixed_asks(cfg_ref, 400, run.rng)
        stormer.start()
        timer.start()
        hammer(run.ros, cfg_ref, clients, asks, states, tally, run.timeout, stop, changed)
        stormer.join()
        # settle on a known state and check it strictly
        set_parameter(storm_ros, "threshold", thr, run.timeout)
        set_parameter(storm_ros, "default_horizon", dh, run.timeout)
        before = proc.count(r"tables ready: generation")
        set_map(storm_ros, maps[1], run.timeout)
        proc.wait_for_log(r"tables ready: generation", count=before + 1, timeout=READY_S)
        storm_ros.close()
        final = Tally()
        hammer(run.ros, cfg_ref, 4, mixed_asks(refs[2], 120, run.rng),
               [(refs[2], Settings(dh, thr))], final, run.timeout)
        out = {"clients": clients, "seconds": duration, "torn": tally.wrong,
               **tally.summary(), "answers_of_a_later_state": changed[0], "storm": storm,
               "generations": proc.count(r"tables ready: generation"),
               "final_state": final.summary(), "handler_errors": handler_errors(run.ros),
               "rss_mib": memory(proc.proc.pid)}
    finally:
        out["exit_status"] = _stop(proc)
    return out


# -- the whole campaign -----------------------------------------------------------------------
def _commit() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def run_campaign(phases: list[str], quick: bool, seed: int = 0, timeout: float = 10.0,
                 keep: bool = False) -> dict:
    """Run ``phases`` (letters of :data:`PHASES`); the summary."""
    t_start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="reach_campaign_"))
    ros = SpinningNode("reach_campaign_client")
    run = Run(quick, timeout, np.random.default_rng(seed), tmp, ros)
    random.seed(seed)
    summary: dict[str, Any] = {
        "commit": _commit(), "machine": f"{platform.node()} {platform.machine()}, "
        f"{os.cpu_count()} cores", "command": " ".join(["python -m reach_ros.experiments."
                                                      "campaign", *sys.argv[1:]]),
        "quick": quick, "seed": seed, "phases": {}}
    try:
        if {"a", "b"} & set(phases):
            params = small_params(tmp, **{"robot": {"radius": 0.3}})
            proc = run.node("main", params)
            try:
                ref = Reference(params)
                summary["rss_mib_ready"] = memory(proc.proc.pid)
                if "a" in phases:
                    summary["phases"]["a_clients"] = phase_clients(run, proc, ref)
                if "b" in phases:
                    summary["phases"]["b_bad_input"] = phase_bad_input(run, proc, ref)
            finally:
                summary["main_exit_status"] = _stop(proc)
        for letter, key, fn in (("c", "c_blocked", phase_blocked), ("d", "d_kills", phase_kills),
                                ("e", "e_corrupt", phase_corrupt),
                                ("f", "f_storms", phase_storms)):
            if letter in phases:
                t0 = time.perf_counter()
                summary["phases"][key] = fn(run)
                summary["phases"][key]["phase_seconds"] = round(time.perf_counter() - t0, 1)
    finally:
        ros.close()
        if keep:
            summary["scratch"] = str(tmp)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    summary["totals"] = totals(summary["phases"])
    summary["seconds"] = round(time.perf_counter() - t_start, 1)
    return summary


def _walk(d: Any, key: str) -> int:
    if isinstance(d, dict):
        return sum((v if k == key and isinstance(v, int) else _walk(v, key))
                   for k, v in d.items())
    return 0


def totals(phases: dict) -> dict[str, int]:
    """The campaign's figures over all phases (issue 22, "How it is shown")."""
    return {"checked": _walk(phases, "checked"), "wrong": _walk(phases, "wrong"),
            "lost": _walk(phases, "lost") - _walk(phases.get("f_storms", {}).get("storm", {}),
                                                  "lost"),
            "kills": _walk(phases.get("d_kills", {}), "kills"),
            "files_corrupted": _walk(phases.get("e_corrupt", {}), "files_corrupted"),
            "torn": phases.get("f_storms", {}).get("torn", 0)}


def markdown(summary: dict) -> str:
    """The summary as a markdown table: one row per phase part."""
    rows = ["| phase | checked | wrong | lost | notes |", "|---|---|---|---|---|"]
    ph = summary["phases"]

    def row(name: str, d: dict, notes: str = "") -> None:
        rows.append(f"| {name} | {d.get('checked', 0)} | {d.get('wrong', 0)} | "
                    f"{d.get('lost', 0)} | {notes} |")

    for n in (1, 8, 32):
        if "a_clients" in ph:
            d = ph["a_clients"][f"clients_{n}"]
            row(f"a. {n} client(s)", d, f"{d['seconds']} s")
    if "b_bad_input" in ph:
        b = ph["b_bad_input"]
        m = b["maps"]
        row("b. bad requests", b["requests"], f"{b['requests']['cases']} cases, defined answer "
            f"each")
        row("b. correct query after each", b["correct_query_after_each"],
            f"set_map: {m['refused']} of {m['sent']} bad maps refused, {m['accepted']} "
            f"accepted; recomputes started {b['recomputes_started']}; VmRSS "
            f"{b['rss_mib_before'].get('VmRSS')} -> {b['rss_mib_after'].get('VmRSS')} MiB, "
            f"VmHWM {b['rss_mib_before'].get('VmHWM')} -> {b['rss_mib_after'].get('VmHWM')} "
            f"MiB; handler_errors {b['handler_errors']}")
    if "c_blocked" in ph:
        c = ph["c_blocked"]
        row("c. blocked engine, 8 clients", c, f"handler_errors {c['handler_errors']}")
    for fmt in ("npz", "zarr"):
        if "d_kills" in ph:
            d = ph["d_kills"][fmt]
            row(f"d. kill -9 ({fmt})", d, f"{d['kills']} kills ({d['kills_after_a_write_began']} "
                f"with the cache written to: {d['entries_left_by_kills']} entries left); restarts "
                f"loaded "
                f"{d['tables_loaded']} tables, recomputed {d['tables_recomputed']}")
    for fmt in ("npz", "zarr"):
        if "e_corrupt" in ph:
            e = ph["e_corrupt"][fmt]
            modes = ", ".join(f"{k} {v}" for k, v in e["modes"].items())
            row(f"e. corrupt ({fmt})", e, f"{e['files_corrupted']} files ({modes}); refused "
                f"{e['files_refused']}, loaded {e['tables_loaded']}, recomputed "
                f"{e['tables_recomputed']}")
    if "f_storms" in ph:
        f = ph["f_storms"]
        s = f["storm"]
        row(f"f. storm, {f['clients']} clients", f, f"torn {f['torn']}; {s['set_map']} set_map, "
            f"{s['recompute']} recompute, {s['parameters']} parameter changes in "
            f"{f['seconds']:g} s; {f['answers_of_a_later_state']} answers of a later state")
        row("f. after the storm", f["final_state"], "final state checked strictly")
    t = summary["totals"]
    rows.append(f"| **total** | {t['checked']} | {t['wrong']} | {t['lost']} | kills "
                f"{t['kills']}, corrupt files {t['files_corrupted']}, torn {t['torn']} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smaller campaign (minutes)")
    ap.add_argument("--phases", default=",".join(PHASES),
                    help=f"comma-separated letters of {','.join(PHASES)} (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=10.0,
                    help="seconds an answer may take before it counts as lost")
    ap.add_argument("--json", help="also write the summary to this file")
    ap.add_argument("--keep", action="store_true",
                    help="keep the scratch directory (node logs, caches) and say where")
    args = ap.parse_args(argv)
    phases = [p.strip() for p in args.phases.split(",") if p.strip()]
    unknown = sorted(set(phases) - set(PHASES))
    if unknown:
        print(f"campaign: error: unknown phase {unknown[0]!r}; expected {PHASES}",
              file=sys.stderr)
        return 2
    summary = run_campaign(phases, args.quick, args.seed, args.timeout, args.keep)
    text = json.dumps(summary, indent=2, default=str)
    print(text)
    print(markdown(summary))
    if args.json:
        Path(args.json).write_text(text)
    t = summary["totals"]
    return 0 if t["wrong"] == 0 and t["lost"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

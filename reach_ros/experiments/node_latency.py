"""Latency of reach_node's query services and its start-up time; numbers, never assertions.

    reach-ros bench --suite node
    python -m reach_ros.experiments.node_latency [--params config/paper_room.yaml] [--calls 2000]

Measured in one run, over DDS on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a
domain id and namespace of its own):

* the transport floor: a trivial std_srvs/Trigger echo served by a plain rclpy node in another
  process (SingleThreadedExecutor), called exactly like the node's services;
* ``get_plan`` from random free starts at the default horizon (full nominal paths), and with
  a one-step deadline (the action lookup alone: two-pose paths);
* ``query_map`` over a rotation of safe-set and risk queries at several horizons;

each as p50/p99 over ``--calls`` calls, interleaved in blocks of 100 so that drifts of the
machine's load hit all of them alike, with their ratios to the floor. The client is the one
the tests use: its executor spins in its own thread; a call is call_async + an event. Also the
client-side cost of deserialising one plan response (part of every get_plan round trip).

Start-up: from process start to the first non-empty get_plan answer seen by an already running
client, cold (empty cache) and from the cache (the node's own "N s after reach_node started"
log line, measured from its entry point, is reported next to it).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# one domain id for this run and its subprocesses (the echo server re-imports this file)
os.environ["ROS_DOMAIN_ID"] = os.environ.setdefault("_REACH_BENCH_DOMAIN",
                                                    str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from nav_msgs.srv import GetPlan, LoadMap  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from reach_ros.config import load_params_file  # noqa: E402
from reach_ros.experiments.common import paper_params_file  # noqa: E402
from reach_ros.model import build_model  # noqa: E402
from reach_ros.ros.spinner import SpinningNode  # noqa: E402

# the root namespace, so that parameters files keyed 'reach_node:' apply; the domain id above
# keeps this run apart from others
NODE = "/reach_node"
ECHO = "/reach_bench_echo"


def echo_server(name: str) -> None:
    """The floor: a trivial Trigger echo on a default rclpy node."""
    rclpy.init()
    node = Node("echo_server")
    node.create_service(Trigger, name, lambda req, res: setattr(res, "success", True) or res)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


class Client(SpinningNode):
    """Service calls from a node whose executor spins in its own thread (the package's one
    client spinner, :class:`reach_ros.ros.spinner.SpinningNode`)."""

    def __init__(self) -> None:
        super().__init__("bench_client")

    def call(self, srv, name: str, request, timeout: float = 10.0):
        return self.call_client(self.client(srv, name), request, timeout)


def plan_request(x: float, y: float, steps: int = 0) -> GetPlan.Request:
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = float(x), float(y)
    if steps:
        req.start.header.stamp.sec = 1
        req.goal.header.stamp.sec = 1 + steps  # the default plan.step_period is 1 s
    return req


def start_node(params: Path, cache: Path, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "reach_ros.ros.node", "--ros-args", "--params-file", str(params),
         "-p", f"cache_dir:={cache}"],
        stdout=open(log, "wb"), stderr=subprocess.STDOUT, cwd=log.parent)


def time_to_first_plan(client: Client, params: Path, cache: Path, log: Path,
                       start: tuple[float, float], problem: str) -> tuple[float, float | None]:
    """Seconds from Popen to the first non-empty plan; the node's own figure from its log."""
    name = f"{NODE}/{problem}/get_plan"
    plan_client = client.client(GetPlan, name)
    t0 = time.perf_counter()
    proc = start_node(params, cache, log)
    try:
        while True:
            while not plan_client.wait_for_service(timeout_sec=0.01):
                if proc.poll() is not None or time.perf_counter() - t0 > 60:
                    raise RuntimeError(f"{name} did not appear: {log.read_text()}")
            if client.call(GetPlan, name, plan_request(*start)).plan.poses:
                served = time.perf_counter() - t0
                break
            time.sleep(0.002)
        match = re.search(r"tables ready: .* ([0-9.]+) s after (?:process start|\S+ started)",
                          log.read_text())
        return served, float(match.group(1)) if match else None
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)


def measure(client: Client, kinds: dict, calls: int, block: int) -> dict[str, list]:
    """Latencies (s) per kind over ``calls`` calls, in rotating blocks of ``block`` after two
    warm-up rounds; also the measured get_plan responses, under "get_plan responses"."""
    samples: dict[str, list] = {k: [] for k in kinds}
    samples["get_plan responses"] = []
    for rnd in range(-2, calls // block):
        order = list(kinds)
        order = order[rnd % len(order):] + order[: rnd % len(order)]
        for kind in order:
            srv, name, make = kinds[kind]
            for i in range(block):
                req = make(rnd * block + i)
                t = time.perf_counter()
                res = client.call(srv, name, req)
                dt = time.perf_counter() - t
                if rnd >= 0:
                    samples[kind].append(dt)
                    if kind == "get_plan":
                        samples["get_plan responses"].append(res)
    return samples


def percentiles(samples: list[float]) -> tuple[float, float]:
    a = np.sort(np.asarray(samples)) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--params", type=Path, default=None,
                        help="parameters file (default: the shipped config/paper_room.yaml)")
    parser.add_argument("--problem", default=None, help="default: the file's first")
    parser.add_argument("--calls", type=int, default=2000, help="calls per measured kind")
    parser.add_argument("--starts", type=int, default=5, help="start-up repetitions")
    parser.add_argument("--echo-server", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo_server:
        echo_server(args.echo_server)
        return 0

    args.params = args.params or paper_params_file()
    cfg = load_params_file(args.params)
    problem = args.problem or cfg["problems"][0]
    model = build_model(cfg)
    rng = np.random.default_rng(0)
    free = model.grid.centres()[model.safe_mask.ravel()]
    starts = free[rng.integers(len(free), size=256)] + rng.uniform(-0.45, 0.45, (256, 2)) * \
        np.asarray(model.grid.resolution)
    n = cfg["horizon"]
    urls = [f"safe_set?p={p}&horizon={h}" for p in (0.5, 0.9, 0.99) for h in (n, n // 2, 10)]
    urls += [f"risk?horizon={h}" for h in (n, n // 2, 10)]

    tmp = Path(tempfile.mkdtemp(prefix="reach_bench_"))
    client = Client()
    echo = subprocess.Popen([sys.executable, "-m", "reach_ros.experiments.node_latency",
                             "--echo-server", ECHO])
    try:
        # the client's own discovery start-up (about 2.5 s for a fresh participant) is not the
        # node's: let the client find the echo server first
        if not client.client(Trigger, ECHO).wait_for_service(timeout_sec=30):
            raise RuntimeError(f"{ECHO} did not appear")
        cold, warm = [], []
        for i in range(args.starts):
            cache = tmp / f"cache{i}"
            cold.append(time_to_first_plan(client, args.params, cache, tmp / f"cold{i}.log",
                                           tuple(starts[0]), problem))
            warm.append(time_to_first_plan(client, args.params, cache, tmp / f"warm{i}.log",
                                           tuple(starts[0]), problem))

        proc = start_node(args.params, tmp / "cache0", tmp / "latency.log")
        try:
            plan_srv, map_srv = f"{NODE}/{problem}/get_plan", f"{NODE}/{problem}/query_map"
            for srv, name in ((GetPlan, plan_srv), (LoadMap, map_srv), (Trigger, ECHO)):
                if not client.client(srv, name).wait_for_service(timeout_sec=30):
                    raise RuntimeError(f"{name} did not appear")
            while not client.call(GetPlan, plan_srv, plan_request(*starts[0])).plan.poses:
                time.sleep(0.01)

            kinds = {
                "floor (Trigger echo)": (Trigger, ECHO, lambda i: Trigger.Request()),
                "get_plan": (GetPlan, plan_srv, lambda i: plan_request(*starts[i % len(starts)])),
                "get_plan, 1 step": (GetPlan, plan_srv,
                                     lambda i: plan_request(*starts[i % len(starts)], steps=1)),
                "query_map": (LoadMap, map_srv,
                              lambda i: LoadMap.Request(map_url=urls[i % len(urls)])),
            }
            block = 100
            samples = measure(client, kinds, args.calls, block)
            poses = [len(res.plan.poses) for res in samples.pop("get_plan responses")]
            mean_poses = float(np.mean(poses))
            typical = client.call(GetPlan, plan_srv, plan_request(*starts[int(np.argmin(
                np.abs(np.asarray(poses[: len(starts)]) - mean_poses)))]))
            blob = serialize_message(typical)
            t = time.perf_counter()
            for _ in range(200):
                deserialize_message(blob, GetPlan.Response)
            deser_ms = (time.perf_counter() - t) / 200 * 1e3
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
    finally:
        echo.send_signal(signal.SIGINT)
        echo.wait(30)
        client.close()
        shutil.rmtree(tmp, ignore_errors=True)

    floor50, floor99 = percentiles(samples["floor (Trigger echo)"])
    print(f"reach_node latency, {args.params.name}, problem {problem}, "
          f"{args.calls} calls per kind (interleaved blocks of {block})")
    print(f"{'kind':<22} {'p50 ms':>8} {'p99 ms':>8} {'p50/floor':>10} {'p99/floor':>10}")
    for kind, values in samples.items():
        p50, p99 = percentiles(values)
        print(f"{kind:<22} {p50:8.3f} {p99:8.3f} {p50 / floor50:10.2f} {p99 / floor99:10.2f}")
    print(f"get_plan paths: mean {mean_poses:.1f} poses (max {max(poses)}); deserialising one "
          f"{len(typical.plan.poses)}-pose response in the client alone takes {deser_ms:.3f} ms")
    print("start-up to the first served plan (client-observed; node's own log in brackets):")
    for label, runs in (("cold (empty cache)", cold), ("from the cache", warm)):
        text = ", ".join(f"{s:.2f} s [{n:.2f} s]" if n is not None else f"{s:.2f} s"
                         for s, n in runs)
        print(f"  {label:<20} {text}; median {np.median([s for s, _ in runs]):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

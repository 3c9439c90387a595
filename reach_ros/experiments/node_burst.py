"""Burst losses of reach_node's services: n clients calling at the same instant; numbers only.

    python -m reach_ros.experiments.node_burst [--clients 32 128] [--rounds 5] [--depth 1000 10]

For each request-queue depth (the node's ``service_queue_depth``) and each client response
history depth, a node is started on a small configuration; a client process makes ``n`` rclpy
service clients of ``get_plan`` (each its own DDS reader/writer pair), waits until every one sees
the service, then sends all ``n`` requests back to back and counts the answers that arrive
within ``--timeout`` seconds. Reported: requests lost per round (min / median / max), over
``--rounds`` rounds. All on localhost (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), in a domain id
and namespace of this run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


from nav_msgs.srv import GetPlan  # noqa: E402

from reach_ros.experiments.node_process import (  # noqa: E402
    NAMESPACE,
    small_params,
    start_node,
    wait_ready,
)
from reach_ros.ros.server import service_qos  # noqa: E402
from reach_ros.ros.spinner import SpinningNode as RosClient  # noqa: E402


def burst(ros: RosClient, clients: list, timeout: float) -> int:
    """Send one request per client at once; how many were answered within ``timeout``."""
    done = threading.Semaphore(0)
    futures = []
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
    for client in clients:
        future = client.call_async(req)
        future.add_done_callback(lambda _: done.release())
        futures.append(future)
    deadline = time.monotonic() + timeout
    answered = 0
    while answered < len(futures) and done.acquire(timeout=max(0.0, deadline - time.monotonic())):
        answered += 1
    for client, future in zip(clients, futures):
        if not future.done():
            client.remove_pending_request(future)
    return answered


def make_clients(ros: RosClient, n: int, depth: int | None = None,
                 timeout: float = 30.0) -> list:
    """``n`` separate clients of the node's get_plan, each matched with the service; ``depth``:
    their response history (None: rclpy's default, services_default = 10)."""
    name = f"{NAMESPACE}/reach_node/reach_avoid_max/get_plan"
    kwargs = {} if depth is None else {"qos_profile": service_qos(depth)}
    clients = [ros.node.create_client(GetPlan, name, **kwargs) for _ in range(n)]
    for client in clients:
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"{name} not available within {timeout} s")
    return clients


def measure(depth: int, sizes: list[int], rounds: int, timeout: float,
            client_depth: int | None) -> dict[int, list[int]]:
    tmp = Path(tempfile.mkdtemp(prefix="reach_burst_"))
    proc = start_node(tmp, small_params(tmp, service_queue_depth=depth), name=f"d{depth}")
    ros = RosClient("reach_burst_client")
    lost: dict[int, list[int]] = {}
    try:
        wait_ready(proc)
        for n in sizes:
            clients = make_clients(ros, n, client_depth)
            lost[n] = [n - burst(ros, clients, timeout) for _ in range(rounds)]
            for client in clients:
                ros.node.destroy_client(client)
    finally:
        ros.close()
        proc.stop()
    return lost


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, nargs="+", default=[32, 128])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--depth", type=int, nargs="+", default=[1000, 10])
    ap.add_argument("--client-depth", type=int, nargs="+", default=[0, 1000],
                    help="response history of the clients (0: rclpy's default, 10)")
    ap.add_argument("--timeout", type=float, default=10.0)
    args = ap.parse_args()
    print("| service_queue_depth | client depth | clients | lost per burst: min / median / "
          "max | rounds |")
    print("|---|---|---|---|---|")
    for depth in args.depth:
        for cdepth in args.client_depth:
            lost = measure(depth, args.clients, args.rounds, args.timeout, cdepth or None)
            for n, values in lost.items():
                print(f"| {depth} | {cdepth or 'default (10)'} | {n} | {min(values)} / "
                      f"{statistics.median(values):g} / {max(values)} | {len(values)} |",
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

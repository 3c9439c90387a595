"""The shield's numbers: command latency against a plain relay, and the closed loop.

    reach-ros bench --suite shield [--quick]
    python -m reach_ros.experiments.bench_shield [--params config/unicycle_room.yaml]
        [--calls 2000] [--episodes 20] [--skip-latency] [--skip-loop]

* **Latency** (over DDS, one run): a plain rclpy Twist relay (another process,
  SingleThreadedExecutor) and ``reach_shield`` on ``--params`` (default the shipped unicycle
  room), both fed by one client that publishes a fresh pose at 20 Hz and, ping-pong, one
  command at a time to each in turn, timing from publish to the output's arrival: p50 / p99
  of each, and the difference.
* **Closed loop** (in process, :mod:`reach_ros.shield.sim` + the pure shield, on the coarse
  room: 1 m cells, 16 yaw bins, horizon 40): episodes of 40 steps from random free starts
  with the random-walk teleop and the greedy go-to-goal driver, without and with the shield
  (invariance for the mission, budget rule, p = 0.9): collision, goal and intervention rates;
  the promise checked where the shield admits the episode (success >= b_0 - 3 sampling
  errors); and a reach-avoid run to the dock from starts within reach.
* **Q of the command**: at random poses and commands, the Q of the nearest table action
  against a Monte Carlo estimate of E[V_{h-1}(x')] for the exact command from the exact pose.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ["ROS_DOMAIN_ID"] = os.environ.setdefault("_REACH_BENCH_DOMAIN",
                                                    str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from reach_ros.experiments.common import paper_params_file  # noqa: E402

#: the greedy driver's goal: the dock's centre (config/unicycle_room.yaml's target)
DOCK = (4.0, 46.0)
COARSE = {"grid.resolution": 1.0, "grid.yaw_bins": 16, "horizon": 40, "default_horizon": 40}
#: one namespace for this run and its relay subprocess
NS = os.environ.setdefault("_REACH_SHIELD_BENCH_NS", f"/shieldbench{os.getpid()}")


# -- latency ------------------------------------------------------------------------------
def relay_main() -> int:
    """A plain Twist relay: relay_in -> relay_out (the floor the shield is compared with)."""
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.executors import ExternalShutdownException

    from reach_ros.ros.shield_node import CMD_QOS

    rclpy.init()
    node = rclpy.create_node("relay", namespace=NS)
    pub = node.create_publisher(Twist, "relay_out", CMD_QOS)
    node.create_subscription(Twist, "relay_in", pub.publish, CMD_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


def _shield_params(params: Path, tmp: Path, quick: bool) -> Path:
    doc = yaml.safe_load(params.read_text())
    section = doc["/**"]["ros__parameters"]
    if quick:
        section["grid"]["resolution"] = 1.0
        section["grid"]["yaw_bins"] = 16
        section["horizon"] = section["default_horizon"] = 40
    section["shield"] = {"threshold": 0.9, "pose_timeout": 5.0}
    # a cache of the bench's own, unbounded: the shipped table (2.9 GB) is over the default
    # 1 GiB bound, so any node trimming the shared cache would evict it between runs
    section["cache_dir"] = str(Path.home() / ".cache" / "reach_ros" / "bench-shield")
    section["cache_max_mb"] = 0.0
    out = tmp / "shield.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def bench_latency(params: Path, calls: int, quick: bool) -> dict:
    """p50 / p99 of relay and shield (module docstring)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped, Twist

    from reach_ros.ros.shield_node import CMD_QOS, POSE_QOS
    from reach_ros.ros.spinner import SpinningNode

    tmp = Path(tempfile.mkdtemp(prefix="shield-bench-"))
    shield_file = _shield_params(params, tmp, quick)
    env = {**os.environ, "RCUTILS_COLORIZED_OUTPUT": "0"}
    relay = subprocess.Popen([sys.executable, "-m", "reach_ros.experiments.bench_shield",
                              "--relay"], env=env)
    log = open(tmp / "shield.log", "wb")
    shield = subprocess.Popen([sys.executable, "-m", "reach_ros.ros.shield_node", "--ros-args",
                               "--params-file", str(shield_file), "-r", f"__ns:={NS}"],
                              stdout=log, stderr=subprocess.STDOUT, env=env)
    client = SpinningNode("shield_bench_client")
    n = client.node
    got = threading.Event()
    arrived = {"t": 0.0}

    def on_out(_msg) -> None:
        arrived["t"] = time.perf_counter()
        got.set()

    pubs = {"relay": n.create_publisher(Twist, f"{NS}/relay_in", CMD_QOS),
            "shield": n.create_publisher(Twist, f"{NS}/cmd_vel_in", CMD_QOS)}
    n.create_subscription(Twist, f"{NS}/relay_out", on_out, CMD_QOS)
    n.create_subscription(Twist, f"{NS}/cmd_vel_out", on_out, CMD_QOS)
    pose_pub = n.create_publisher(PoseWithCovarianceStamped, f"{NS}/amcl_pose", POSE_QOS)

    def pose() -> None:
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = "map"
        msg.header.stamp = n.get_clock().now().to_msg()
        msg.pose.pose.position.x, msg.pose.pose.position.y = 10.3, 25.6
        msg.pose.pose.orientation.w = 1.0
        pose_pub.publish(msg)

    n.create_timer(0.05, pose)
    try:
        deadline = time.monotonic() + 1800
        while b"shield ready" not in (tmp / "shield.log").read_bytes():
            if shield.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError((tmp / "shield.log").read_text())
            time.sleep(0.5)
        times = {"relay": [], "shield": []}
        missed = {"relay": 0, "shield": 0}
        rng = np.random.default_rng(0)

        def once(which: str) -> float | None:
            msg = Twist()
            msg.linear.x, msg.angular.z = float(rng.uniform(0, 0.5)), float(rng.uniform(-1, 1))
            got.clear()
            t0 = time.perf_counter()
            pubs[which].publish(msg)
            if not got.wait(0.5):
                missed[which] += 1
                return None
            return arrived["t"] - t0

        for which in times:  # discovery, and the first step's Q
            if not any(once(which) is not None for _ in range(100)):
                raise RuntimeError(f"the {which} does not answer")
        for block in range(max(1, calls // 100)):
            for which in (("relay", "shield") if block % 2 == 0 else ("shield", "relay")):
                for _ in range(100):
                    dt = once(which)
                    if dt is not None:
                        times[which].append(dt)
                    time.sleep(0.002)
        out = {}
        for which, ts in times.items():
            ms = np.array(ts) * 1e3
            out[which] = {"p50_ms": float(np.percentile(ms, 50)),
                          "p99_ms": float(np.percentile(ms, 99)), "n": int(len(ms))}
        out["missed"] = missed
        out["p50_difference_ms"] = out["shield"]["p50_ms"] - out["relay"]["p50_ms"]
        return out
    finally:
        client.close()
        for proc in (shield, relay):
            proc.send_signal(2)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


# -- closed loop ----------------------------------------------------------------------------
def _loop_setup(problem: str):
    from reach_ros.config import load_params_file
    from reach_ros.model import build_model, solve
    from reach_ros.shield.query import OneStep
    from reach_ros.shield.shield import ShieldTables

    cfg = load_params_file(paper_params_file("unicycle_room.yaml")).replace(
        **COARSE, problems=[problem])
    model = build_model(cfg)
    table = solve(model, problem)
    return model, ShieldTables(table, OneStep(model.kernel), model.system.actions)


def _rate(k: int, n: int) -> str:
    return f"{k / n:.3f}" if n else "n/a"


def bench_loop(episodes: int, seed: int = 0) -> list[dict]:
    """Closed-loop rows (module docstring)."""
    from reach_ros.shield.shield import Settings, Shield
    from reach_ros.shield.sim import (
        GreedyDriver,
        RandomWalkDriver,
        UnicycleSim,
        free_start,
        run_episode,
    )

    rows = []
    for problem, p in (("invariance_max", 0.9), ("reach_avoid_max", 0.8)):
        model, tables = _loop_setup(problem)
        system = model.system
        rng = np.random.default_rng(seed)
        planar = model.grid.planar()
        starts = []
        while len(starts) < episodes:
            s = free_start(planar, model.safe_region, model.target_region, rng)
            if problem == "reach_avoid_max" and math.hypot(s[0] - DOCK[0], s[1] - DOCK[1]) > 9:
                continue
            starts.append(s)
        drivers = {
            "random walk": lambda r: RandomWalkDriver(r, (0.0, 0.5), (-1.0, 1.0), hold_steps=4),
            "greedy to the dock": lambda r: GreedyDriver(DOCK, 0.5, 1.0),
        }
        for dname, make in drivers.items():
            for shielded in (False, True):
                sim_rng = np.random.default_rng(seed + 1)
                drv_rng = np.random.default_rng(seed + 2)
                sim = UnicycleSim(system, model.safe_region, model.target_region, sim_rng)
                res = []
                for s in starts:
                    shield = None
                    if shielded:
                        shield = Shield(Settings(threshold=p, horizon=40), system.dt)
                        shield.set_tables(tables)
                    res.append(run_episode(sim, make(drv_rng), s, 40, shield))
                n = len(res)
                ok = [(not e.collided) if problem == "invariance_max" else e.reached
                      for e in res]
                row = {"problem": problem, "driver": dname, "shield": shielded,
                       "episodes": n, "collision_rate": _rate(sum(e.collided for e in res), n),
                       "goal_rate": _rate(sum(e.reached for e in res), n),
                       "intervention_rate": _rate(sum(e.modified + e.stopped for e in res),
                                                  sum(e.commands for e in res)),
                       "success_rate": _rate(sum(ok), n)}
                if shielded:
                    adm = [k for k, e in enumerate(res) if e.admitted]
                    m = len(adm)
                    wins = sum(ok[k] for k in adm)
                    se = math.sqrt(p * (1 - p) / m) if m else float("nan")
                    row.update({"admitted": m, "admitted_success": _rate(wins, m),
                                "promise_b0": p, "bound_b0_minus_3se": round(p - 3 * se, 3),
                                "promise_kept": bool(m and wins / m >= p - 3 * se),
                                "restarts": sum(e.restarts for e in res)})
                rows.append(row)
                print(row, file=sys.stderr, flush=True)
    return rows


def _mc_q(model, v_next: np.ndarray, x: np.ndarray, u: np.ndarray, draws: int,
          rng: np.random.Generator) -> tuple[float, float]:
    """Monte Carlo E[V_{h-1}(x')] of command ``u`` from the exact pose ``x`` through the
    system's one-step distribution, the swept path checked against the true geometry (the
    footprint-inflated obstacles): (estimate, its standard error)."""
    system, grid = model.system, model.grid
    w = system.sample_noise(rng, draws)
    path = system.path(np.repeat(x[None], draws, 0), np.repeat(u[None], draws, 0), w, 32)
    safe = np.all(model.safe_region.contains(path.reshape(-1, 3)).reshape(path.shape[:2]),
                  axis=0)
    idx = grid.cell_index(path[-1])
    vals = np.where((idx >= 0) & safe, v_next[np.maximum(idx, 0)], 0.0)
    return float(vals.mean()), float(vals.std() / math.sqrt(draws))


def bench_command_q(samples: int = 200, draws: int = 2000, seed: int = 0) -> dict:
    """Which Q judges a command (module docstring): at random free poses x whose cell's
    actions differ (Q spread >= 0.05: near walls; elsewhere every Q is 1) and commands u,

    * ``q_table``: the table's Q_h of u's nearest action a at x's cell (what the shield uses);
    * ``q_action``: E[V_{h-1}(x')] of that action a from the exact pose x (Monte Carlo);
    * ``q_command``: E[V_{h-1}(x')] of the exact command u from the exact pose x.

    ``q_action - q_command`` is the error of rounding the command to its nearest action (what
    ``shield.output: command`` adds), ``q_table - q_action`` that of the cell (the grid chain's
    cell average against the pose), ``q_table - q_command`` both. Counted: how often a gap is
    optimistic (the table's number above the exact one) beyond 3 standard errors.
    """
    model, tables = _loop_setup("invariance_max")
    from reach_ros.shield.sim import free_start

    grid = model.grid
    rng = np.random.default_rng(seed)
    h = 20
    v_next = tables.table.values[tables.table.horizon - h + 1].reshape(-1)
    sv = np.ptp(tables.actions[:, 0])
    sw = np.ptp(tables.actions[:, 1])
    rows = []
    while len(rows) < samples:
        x = free_start(grid.planar(), model.safe_region, model.target_region, rng)
        cell = int(grid.cell_index(x[None])[0])
        q_all = tables.q(cell, h)
        if q_all.max() - q_all.min() < 0.05:
            continue  # the actions hardly differ here (most of the room: V = 1 for all)
        u = np.array([rng.uniform(0, 0.5), rng.uniform(-1, 1)])
        a = int(np.argmin(np.hypot((tables.actions[:, 0] - u[0]) / sv,
                                   (tables.actions[:, 1] - u[1]) / sw)))
        q_table = float(q_all[a])
        q_action, se_a = _mc_q(model, v_next, x, tables.actions[a], draws, rng)
        q_command, se_c = _mc_q(model, v_next, x, u, draws, rng)
        rows.append((q_table, q_action, q_command, se_a, se_c))
    r = np.array(rows)
    se_ac = np.hypot(r[:, 3], r[:, 4])

    def gap(d: np.ndarray, se: np.ndarray) -> dict:
        return {"mean": float(d.mean()), "mean_abs": float(np.abs(d).mean()),
                "p95_abs": float(np.percentile(np.abs(d), 95)), "max": float(d.max()),
                "optimistic_beyond_3se": int(np.sum(d > 3 * se + 1e-9))}

    return {"samples": samples, "draws": draws, "horizon": h,
            "table_minus_command": gap(r[:, 0] - r[:, 2], r[:, 4]),
            "action_minus_command": gap(r[:, 1] - r[:, 2], se_ac),
            "table_minus_action": gap(r[:, 0] - r[:, 1], r[:, 3]),
            "mean_q_table": float(r[:, 0].mean()), "mean_q_command": float(r[:, 2].mean())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_shield", description=__doc__.split("\n\n")[0])
    parser.add_argument("--relay", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--params", type=Path, default=None)
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--skip-latency", action="store_true")
    parser.add_argument("--skip-loop", action="store_true")
    args = parser.parse_args(argv)
    if args.relay:
        return relay_main()
    import json

    out = {}
    if not args.skip_latency:
        params = args.params or paper_params_file("unicycle_room.yaml")
        out["latency"] = bench_latency(params, 300 if args.quick else args.calls, args.quick)
        print(json.dumps(out["latency"]), flush=True)
    if not args.skip_loop:
        out["loop"] = bench_loop(20 if args.quick else args.episodes)
        out["command_q"] = bench_command_q(40 if args.quick else 200)
        print(json.dumps(out["command_q"]), flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``python -m reach_ros.ros.shield_sim``: the simulated robot and its driver over ROS 2.

A node that is both the robot and the driver of :mod:`reach_ros.shield.sim`, for trying the
shield and for its closed-loop test: it publishes the true pose (``amcl_pose``,
geometry_msgs/PoseWithCovarianceStamped in ``map``, every 1 / ``--rate`` s), integrates the
last ``cmd_vel_out`` (geometry_msgs/Twist) at that rate with the unicycle's noise and checks
collisions continuously against the parameters file's geometry (footprint included), and
publishes the driver's command on ``cmd_vel_in`` every 1 / ``--command-rate`` s. Run without
the shield by remapping: ``-r cmd_vel_out:=cmd_vel_in``. Episodes start from random free
starts (or ``--start x y yaw``) and end on a collision, on the goal, or after ``--steps``
model steps; each ends with one JSON line on stdout and on ``~/episodes`` (std_msgs/String).

``--lockstep`` runs on the simulator's own clock instead of the wall clock, as fast as the
shield answers: for a shield started with ``-p use_sim_time:=true``. Each command period the
node publishes ``/clock`` (rosgraph_msgs/Clock), then the pose stamped with it, then (after
``--clock-lead`` seconds, so that the shield's clock has moved first) the command, waits for
the one ``cmd_vel_out`` the shield answers it with (``--reply-timeout``; none: zero velocity,
counted as ``missed``) and integrates that for the period. Between episodes the clock jumps by
three model steps, so that the shield's running step and episode end (more than 2 dt).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped, Twist
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from ..model import build_grid, build_regions, build_system
from ..shield.sim import GreedyDriver, RandomWalkDriver, UnicycleSim, free_start
from .shield_node import CMD_QOS, LATCHED, POSE_QOS, split_params_file

#: lockstep: the simulator's clock at the start (seconds; ROS time 0 means "no clock yet")
LOCKSTEP_EPOCH = 1000.0


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="shield_sim", description=__doc__.split("\n\n")[0])
    parser.add_argument("params_file", type=Path, help="the shield's parameters file")
    parser.add_argument("--driver", choices=("greedy", "random"), default="greedy")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--steps", type=int, default=40, help="model steps per episode")
    parser.add_argument("--rate", type=float, default=20.0, help="Hz of the simulation")
    parser.add_argument("--command-rate", type=float, default=10.0, help="Hz of the driver")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--start", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"))
    parser.add_argument("--goal", type=float, nargs=2, default=None, metavar=("X", "Y"),
                        help="the greedy driver's goal (default: the target's centre)")
    parser.add_argument("--node-name", default="shield_sim")
    parser.add_argument("--lockstep", action="store_true",
                        help="run on the simulator's own /clock, one command at a time")
    parser.add_argument("--reply-timeout", type=float, default=2.0,
                        help="lockstep: seconds to wait for the shield's answer")
    parser.add_argument("--clock-lead", type=float, default=0.002,
                        help="lockstep: seconds between /clock and the command")
    return parser.parse_args(argv)


class SimNode(Node):
    """The robot and the driver (module docstring)."""

    def __init__(self, args: argparse.Namespace):
        super().__init__(args.node_name)
        cfg, _ = split_params_file(args.params_file, "reach_shield")
        self.grid = build_grid(cfg).planar()
        system = build_system(cfg)
        safe, target = build_regions(cfg, None, build_grid(cfg))
        self.rng = np.random.default_rng(args.seed)
        self.sim = UnicycleSim(system, safe, target, self.rng, rate=args.rate)
        self.safe, self.target = safe, target
        speeds, rates = np.array(system.speeds), np.array(system.turn_rates)
        if args.driver == "greedy":
            boxes = cfg["target.boxes"]
            goal = args.goal or ((boxes[0] + boxes[2]) / 2, (boxes[1] + boxes[3]) / 2)
            self.driver = GreedyDriver(tuple(goal), float(speeds.max()), float(rates.max()))
        else:
            self.driver = RandomWalkDriver(self.rng, (float(speeds.min()), float(speeds.max())),
                                           (float(rates.min()), float(rates.max())),
                                           hold_steps=int(args.command_rate * system.dt * 4))
        self.args = args
        self.frame_id = cfg["frame_id"]
        self._cmd = (0.0, 0.0)
        self._lock = threading.Lock()
        self._pose = self.create_publisher(PoseWithCovarianceStamped, "amcl_pose", POSE_QOS)
        self._driver_out = self.create_publisher(Twist, "cmd_vel_in", CMD_QOS)
        self._episodes = self.create_publisher(String, "~/episodes", LATCHED)
        self.create_subscription(Twist, "cmd_vel_out", self._on_cmd, CMD_QOS)
        self.done = threading.Event()
        self.results: list[dict] = []
        self._replies = 0
        self._reply = threading.Condition(self._lock)
        self._commands = self._changed = self._missed = 0
        if args.lockstep:
            self._clock = self.create_publisher(Clock, "/clock", 10)
            self._sim_clock = LOCKSTEP_EPOCH
            return
        self._sim_clock = None
        self._start_episode()
        self.create_timer(1.0 / args.rate, self._tick)
        self.create_timer(1.0 / args.command_rate, self._drive)

    def _start_episode(self) -> None:
        start = (np.array(self.args.start) if self.args.start is not None
                 else free_start(self.grid, self.safe, self.target, self.rng))
        self.sim.reset(start)
        self._cmd = (0.0, 0.0)
        self._commands = self._changed = self._missed = 0
        self._t0 = time.monotonic()
        self._publish_pose()

    def _on_cmd(self, msg: Twist) -> None:
        with self._lock:
            self._cmd = (msg.linear.x, msg.angular.z)
            self._changed += (msg.linear.x, msg.angular.z) != self._asked
            self._replies += 1
            self._reply.notify_all()

    # -- lockstep -------------------------------------------------------------------------
    def run_lockstep(self) -> None:
        """Episodes on the simulator's clock (module docstring); the executor spins in
        another thread."""
        args = self.args
        period = 1.0 / args.command_rate
        deadline = time.monotonic() + 30.0
        while self._driver_out.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError("nobody subscribes to cmd_vel_in")
            time.sleep(0.01)
        self._warm_up()
        self._start_episode()
        while not self.done.is_set() and rclpy.ok():
            v, w = self._command(*self.driver(self.sim.state))
            self.sim.advance(v, w, period)
            self._sim_clock += period
            steps = self.sim.time / self.sim.system.dt
            reached = self.sim.in_target()
            if self.sim.collided or reached or steps >= args.steps - 1e-9:
                self._sim_clock += 3 * self.sim.system.dt
                self._end_episode(reached, steps)

    def _command(self, v: float, w: float) -> tuple[float, float]:
        """Publish the clock, the pose and (v, w); the answer (zero when none came)."""
        self._publish_clock()
        self._publish_pose()
        time.sleep(self.args.clock_lead)
        with self._lock:
            asked = self._replies
        self._asked = (v, w)
        self._commands += 1
        msg = Twist()
        msg.linear.x, msg.angular.z = float(v), float(w)
        self._driver_out.publish(msg)
        with self._lock:
            if not self._reply.wait_for(lambda: self._replies > asked,
                                        timeout=self.args.reply_timeout):
                self._missed += 1
                return 0.0, 0.0
            return self._cmd

    def _warm_up(self) -> None:
        """Until a command is answered by a moving one (the shield has the clock, the pose
        and its table), without moving the robot; then the clock jumps past the step."""
        start = (np.array(self.args.start) if self.args.start is not None
                 else free_start(self.grid, self.safe, self.target, self.rng))
        self.sim.reset(start)
        speed = float(np.max(self.sim.system.speeds))
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            if self._command(speed, 0.0) != (0.0, 0.0):
                break
            self._sim_clock += 3 * self.sim.system.dt
        else:
            raise RuntimeError("the shield never answered with a moving command")
        self._sim_clock += 3 * self.sim.system.dt

    def _publish_clock(self) -> None:
        self._clock.publish(Clock(clock=self._stamp()))

    def _stamp(self):
        if self._sim_clock is None:
            return self.get_clock().now().to_msg()
        return Time(seconds=self._sim_clock).to_msg()

    def _drive(self) -> None:
        v, w = self.driver(self.sim.state)
        self._asked = (v, w)
        self._commands += 1
        msg = Twist()
        msg.linear.x, msg.angular.z = float(v), float(w)
        self._driver_out.publish(msg)

    _asked = (0.0, 0.0)

    def _tick(self) -> None:
        if self.done.is_set():
            return
        with self._lock:
            v, w = self._cmd
        self.sim.advance(v, w, 1.0 / self.args.rate)
        self._publish_pose()
        steps = self.sim.time / self.sim.system.dt
        reached = self.sim.in_target()
        if self.sim.collided or reached or steps >= self.args.steps:
            self._end_episode(reached, steps)

    def _end_episode(self, reached: bool, steps: float) -> None:
        result = {"episode": len(self.results), "collided": self.sim.collided,
                  "reached": bool(reached and not self.sim.collided), "steps": round(steps, 3),
                  "commands": self._commands, "changed": self._changed,
                  "missed": self._missed,
                  "end": [round(float(c), 4) for c in self.sim.state]}
        self.results.append(result)
        print(json.dumps(result), flush=True)
        self._episodes.publish(String(data=json.dumps(result)))
        if len(self.results) >= self.args.episodes:
            self.done.set()
        else:
            self._start_episode()

    def _publish_pose(self) -> None:
        x, y, yaw = self.sim.state
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = self.frame_id
        msg.header.stamp = self._stamp()
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(x), float(y)
        msg.pose.pose.orientation.z = math.sin(yaw / 2)
        msg.pose.pose.orientation.w = math.cos(yaw / 2)
        self._pose.publish(msg)


def _spin(executor: SingleThreadedExecutor, node: SimNode) -> None:
    try:
        while rclpy.ok() and not node.done.is_set():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    ros = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    args = parse_args(argv[1:ros])
    rclpy.init(args=argv)
    node = SimNode(args)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        if args.lockstep:
            spinner = threading.Thread(target=_spin, args=(executor, node), daemon=True)
            spinner.start()
            node.run_lockstep()
        else:
            _spin(executor, node)
        time.sleep(0.5)  # let the last ~/episodes message reach its subscribers
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

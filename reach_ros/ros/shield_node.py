"""``reach_shield``: a probabilistic safety shield on a robot's velocity commands.

It sits in the velocity chain (e.g. between Nav2's velocity smoother and the base): every
``cmd_vel_in`` (geometry_msgs/Twist, or TwistStamped with ``shield.stamped``) goes out on
``cmd_vel_out``, of the same type, passed, replaced by the admissible table action nearest to
it, or zero (:mod:`reach_ros.shield.shield`). The robot's pose comes from ``shield.pose_topic``
(``shield.pose_type``: PoseWithCovarianceStamped as AMCL publishes it, PoseStamped or
Odometry) in the table's ``frame_id``. The node computes (or loads from the table cache, the
same files ``reach_node`` writes) the table of ``shield.problem`` for the unicycle of its
parameters file, in a background thread; until then every command gets zero velocity.

State: ``~/state`` (std_msgs/String, JSON, reliable, transient local, depth 1) every
``shield.state_period`` seconds: the probability at the pose, the last command's Q, the budget,
what the shield did and why; ``/diagnostics``: the counters and the pose's age. What the
shield promises: docs/node.md, "Shield".
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from std_msgs.msg import String

from ..cache import TableCache
from ..config import PARAMETERS, SPECS, ConfigError, ParamSpec, ReachConfig, flatten, validate
from ..core.systems import system_spec
from ..limits import configured_engine
from ..model import build_model, solve, table_key
from ..shield.query import OneStep
from ..shield.shield import OUTPUTS, RULES, Command, Settings, Shield, ShieldTables
from .guard import WarningLimiter, limited
from .headings import pose_yaw
from .params import DEFAULT_SOURCE, declare, descriptor, parameter_values, ros_args
from .plan import PlanError
from .runner import run_executable

NODE_NAME = "reach_shield"
POSE_TYPES = {"PoseWithCovarianceStamped": PoseWithCovarianceStamped,
              "PoseStamped": PoseStamped, "Odometry": Odometry}
#: the shield's own parameters (the rest is the table's schema, reach_ros.config)
SHIELD_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("shield.problem", "string", "",
              "The max-problem whose table judges commands (empty: the first configured)."),
    ParamSpec("shield.rule", "string", "budget",
              "budget: a risk budget carried over an episode of shield.horizon steps "
              "(P(success) >= b_0 in the model); receding: Q_h >= threshold each step.",
              choices=RULES),
    ParamSpec("shield.threshold", "double", 0.9,
              "p: the promised probability (budget rule) or the bar on Q each step (receding).",
              read_only=False, minimum=0.0, maximum=1.0),
    ParamSpec("shield.horizon", "int", 0,
              "Steps of an episode (budget) or of the look-ahead (receding); 0: the table's N.",
              read_only=False, minimum=0, maximum=100000),
    ParamSpec("shield.output", "string", "command",
              "What a passed command becomes: the command itself, or its nearest table action.",
              choices=OUTPUTS),
    ParamSpec("shield.pose_topic", "string", "amcl_pose", "Topic of the robot's pose."),
    ParamSpec("shield.pose_type", "string", "PoseWithCovarianceStamped",
              "Message type of the pose topic.", choices=tuple(POSE_TYPES)),
    ParamSpec("shield.stamped", "bool", False,
              "cmd_vel_in and cmd_vel_out are geometry_msgs/TwistStamped (else Twist)."),
    ParamSpec("shield.pose_timeout", "double", 0.5,
              "Seconds after which a pose (by its stamp) is too old, or too far in the future.",
              read_only=False, minimum=0.0, maximum=3600.0),
    ParamSpec("shield.speed_tolerance", "double", 0.05,
              "m/s beyond the table's speeds that a command may ask (further: zero velocity).",
              minimum=0.0, maximum=100.0),
    ParamSpec("shield.turn_rate_tolerance", "double", 0.1,
              "rad/s beyond the table's turn rates that a command may ask.",
              minimum=0.0, maximum=100.0),
    ParamSpec("shield.speed_scale", "double", 0.0,
              "Speed unit of the intervention metric, m/s (0: the span of the table's speeds).",
              minimum=0.0, maximum=100.0),
    ParamSpec("shield.turn_rate_scale", "double", 0.0,
              "Turn-rate unit of the metric, rad/s (0: the span of the table's turn rates).",
              minimum=0.0, maximum=100.0),
    ParamSpec("shield.state_period", "double", 0.1, "Seconds between ~/state messages.",
              minimum=0.01, maximum=3600.0),
)
SHIELD_SPECS = {s.name: s for s in SHIELD_PARAMETERS}
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: cmd_vel as Nav2 publishes it (SystemDefaultsQoS: reliable, volatile, keep last 10)
CMD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
POSE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def check_shield_value(spec: ParamSpec, value: Any, source: str) -> Any:
    """One shield parameter's value, checked (``ConfigError`` naming it otherwise)."""
    kind_ok = {
        "string": isinstance(value, str),
        "bool": isinstance(value, bool),
        "int": isinstance(value, int) and not isinstance(value, bool),
        "double": isinstance(value, (int, float)) and not isinstance(value, bool),
    }[spec.kind]
    if not kind_ok:
        raise ConfigError(source, spec.name, spec.expected(), value)
    if spec.choices and value not in spec.choices:
        raise ConfigError(source, spec.name, spec.expected(), value)
    if spec.kind in ("int", "double"):
        if not math.isfinite(value) or (spec.minimum is not None and value < spec.minimum) or \
                (spec.maximum is not None and value > spec.maximum):
            raise ConfigError(source, spec.name, spec.expected(), value)
    return float(value) if spec.kind == "double" else value


def split_params_file(path: Path, node: str, strict: bool = True
                      ) -> tuple[ReachConfig | None, dict[str, Any]]:
    """A parameters file's section for ``node``: the table's configuration (validated by
    the schema) and the ``shield.*`` values (validated here). Without ``strict`` only the
    shield parameters' names are checked, and the configuration is None."""
    source = str(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(source, "<file>", "a readable YAML parameters file",
                          str(exc).splitlines()[0]) from None
    section = None
    for key in (node, f"/{node}", f"/**/{node}", "/**", "**"):
        if isinstance(doc, dict) and key in doc:
            section = doc[key]
            break
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
        raise ConfigError(source, f"{node}.ros__parameters",
                          f"a section for node '{node}' ('/**:' or '{node}:') with "
                          "ros__parameters")
    flat = flatten(section["ros__parameters"])
    shield = {k: v for k, v in flat.items() if k.startswith("shield.")}
    for name, value in shield.items():
        spec = SHIELD_SPECS.get(name)
        if spec is None:
            raise ConfigError(source, name, "one of the shield's parameters (docs/node.md, "
                              "\"Shield\")")
        if strict:
            check_shield_value(spec, value, source)
    if not strict:
        return None, shield
    rest = {k: v for k, v in flat.items() if not k.startswith("shield.")}
    return validate(rest, source, path.parent.resolve()), shield


def check_table_config(cfg: ReachConfig) -> None:
    """Refuse what the shield cannot serve, naming the parameter; a system's refusal is its
    declared one (:attr:`reach_ros.core.systems.Capabilities.no_shield`)."""
    why = system_spec(cfg["system.type"]).capabilities.refusal("shield")
    if why is not None:
        raise ConfigError(cfg.source, "system.type",
                          f"a system the shield can judge commands of (not here: {why})",
                          cfg["system.type"])
    if configured_engine(cfg, 0) == "blocked":
        raise ConfigError(cfg.source, "compute.engine", "memory or auto (the shield reads an "
                          "in-memory table)", cfg["compute.engine"])
    if cfg["method"] != "dp":
        raise ConfigError(cfg.source, "method", "dp (the shield's Q is the DP's one-step "
                          "expectation on the table's kernel)", cfg["method"])


def shield_problem(cfg: ReachConfig, name: str) -> str:
    """The problem the shield judges by: ``name``, or the first configured max-problem."""
    problems = list(cfg["problems"])
    if name:
        if name not in problems or not name.endswith("_max"):
            raise ConfigError(cfg.source, "shield.problem", "one of the configured max-problems "
                              f"({', '.join(p for p in problems if p.endswith('_max'))})", name)
        return name
    for p in problems:
        if p.endswith("_max"):
            return p
    raise ConfigError(cfg.source, "problems", "a max-problem for the shield", problems)


class ShieldServing:
    """The shield's topics, tables, state and diagnostics, on ``self`` (an rclpy Node or
    LifecycleNode): :meth:`configure` makes the topics and starts loading the tables,
    :meth:`activate` lets commands through the shield, :meth:`deactivate` answers every
    command with zero velocity, :meth:`cleanup` drops it all. The plain node does all of it
    at start-up; the managed one (:mod:`reach_ros.ros.shield_lifecycle`) on its transitions.
    """

    def _init_shield(self, files: tuple[str, Path] | None, strict: bool) -> None:
        self._source, self._base_dir = files or (DEFAULT_SOURCE, Path.cwd())
        _, refused = declare(self, self._source, strict, own=SHIELD_SPECS)
        self._refused: dict[str, ConfigError] = dict(refused)
        self._refused.update(self._declare_shield(self._source, strict))
        self._lock = threading.Lock()
        self._limiter = WarningLimiter()
        self._warn = limited(self._limiter, "shield", self.get_logger().warning)
        self._pose_received = math.nan  # node-clock seconds of the last pose message
        self.tables_error: str | None = None
        self.cfg: ReachConfig | None = None
        self.problem: str | None = None
        self.settings: Settings | None = None
        self.shield: Shield | None = None
        self.stamped = False
        self._command_frame = ""  # the last TwistStamped command's frame
        self._active = False
        self._generation = 0  # a table loaded for an earlier configuration is dropped
        self._topics: list = []  # publishers, subscriptions, timers made by configure
        self.add_on_set_parameters_callback(self._on_set)

    # -- parameters -----------------------------------------------------------------------
    def _declare_shield(self, source: str, strict: bool) -> dict[str, ConfigError]:
        """Declare the ``shield.*`` parameters; a refused value raises (``strict``) or keeps
        the default and is returned by name (the managed node's configure fails on it)."""
        overrides = getattr(self, "_parameter_overrides", {})
        refused = {}
        for spec in SHIELD_PARAMETERS:
            raw = overrides[spec.name].value if spec.name in overrides else spec.default
            try:
                value = check_shield_value(spec, raw, source)
            except ConfigError as exc:
                if strict:
                    raise
                refused[spec.name] = exc
                value = spec.default
            self.declare_parameter(spec.name, value, descriptor(spec), ignore_override=True)
        return refused

    def _shield_values(self) -> dict[str, Any]:
        return {spec.name: check_shield_value(spec, self.get_parameter(spec.name).value,
                                              self._source) for spec in SHIELD_PARAMETERS}

    def _on_set(self, params) -> SetParametersResult:
        changes = {}
        for p in params:
            spec = SHIELD_SPECS.get(p.name)
            if spec is None:
                if p.name in SPECS and self.cfg is not None:
                    return SetParametersResult(successful=False, reason=(
                        f"{p.name}: the shield's table is fixed while configured (restart "
                        "reach_shield, or cleanup and configure the managed variant)"))
                continue
            try:
                changes[p.name] = check_shield_value(spec, p.value, "ros2 param set")
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        horizon = changes.get("shield.horizon")
        if horizon is not None and self.cfg is not None and horizon > self.cfg["horizon"]:
            return SetParametersResult(successful=False, reason=(
                f"shield.horizon: expected an integer in [0, {self.cfg['horizon']}] (at most "
                f"horizon), got {horizon}"))
        for p in params:
            self._refused.pop(p.name, None)
        with self._lock:
            if self.settings is None:
                return SetParametersResult(successful=True)
            if "shield.threshold" in changes:
                self.settings.threshold = changes["shield.threshold"]
            if horizon is not None:
                self.settings.horizon = horizon or self.cfg["horizon"]
            if "shield.pose_timeout" in changes:
                self.settings.pose_timeout = changes["shield.pose_timeout"]
            if "shield.threshold" in changes or horizon is not None:
                self.shield.restart_episode("threshold or horizon changed")
        return SetParametersResult(successful=True)

    # -- lifecycle of the serving parts ---------------------------------------------------
    def configure(self) -> None:
        """Validate the parameters, make the topics and timers, start loading the tables
        (commands get zero velocity until they are ready). Raises ``ConfigError``."""
        if self._refused:
            raise next(iter(self._refused.values()))
        values = parameter_values([self.get_parameter(spec.name) for spec in PARAMETERS])
        cfg = validate(values, self._source, self._base_dir)
        check_table_config(cfg)
        shield_values = self._shield_values()
        problem = shield_problem(cfg, shield_values["shield.problem"])
        horizon = shield_values["shield.horizon"] or cfg["horizon"]
        if horizon > cfg["horizon"]:
            raise ConfigError(self._source, "shield.horizon", f"an integer in [0, "
                              f"{cfg['horizon']}] (at most horizon)", horizon)
        settings = Settings(
            rule=shield_values["shield.rule"], threshold=shield_values["shield.threshold"],
            horizon=horizon, pose_timeout=shield_values["shield.pose_timeout"],
            speed_tolerance=shield_values["shield.speed_tolerance"],
            turn_rate_tolerance=shield_values["shield.turn_rate_tolerance"],
            speed_scale=shield_values["shield.speed_scale"],
            turn_rate_scale=shield_values["shield.turn_rate_scale"],
            output=shield_values["shield.output"])
        settings.check(cfg["horizon"])
        with self._lock:
            self.cfg, self.problem, self.settings = cfg, problem, settings
            self.shield = Shield(settings, cfg["system.dt"])
            self.tables_error = None
            self._generation += 1
            generation = self._generation
        self.frame_id = cfg["frame_id"]
        self.stamped = shield_values["shield.stamped"]
        cmd_type = TwistStamped if self.stamped else Twist
        pose_type = POSE_TYPES[shield_values["shield.pose_type"]]
        self._out = self.create_publisher(cmd_type, "cmd_vel_out", CMD_QOS)
        self._state = self.create_publisher(String, "~/state", LATCHED)
        self._diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        commands = self.create_subscription(cmd_type, "cmd_vel_in", self._on_cmd, CMD_QOS)
        poses = self.create_subscription(pose_type, shield_values["shield.pose_topic"],
                                         self._on_pose, POSE_QOS)
        self._topics = [
            self._out, self._state, self._diag, commands, poses,
            self.create_timer(shield_values["shield.state_period"], self._publish_state),
            self.create_timer(cfg["diagnostics_period"], self._publish_diagnostics),
        ]
        threading.Thread(target=self._load_tables, args=(cfg, problem, generation),
                         name="shield-tables", daemon=True).start()
        self.get_logger().info(
            f"shield on {commands.topic_name} -> {self._out.topic_name} "
            f"({cmd_type.__name__}), pose {poses.topic_name} "
            f"({pose_type.__name__}, frame {self.frame_id}), problem {problem}, rule "
            f"{settings.rule}, threshold {settings.threshold:g}, horizon {settings.horizon}")

    def activate(self) -> None:
        """Commands go through the shield."""
        self._active = True

    def deactivate(self) -> None:
        """Every command gets zero velocity from now on; one zero velocity goes out at once,
        so that a base holding the last command stops."""
        self._active = False
        if self.shield is not None:
            with self._lock:
                self.shield.halt("inactive")
            zero = Twist()
            if self.stamped:  # stamped now, in the frame the commands came in
                zero = TwistStamped(twist=zero)
                zero.header.stamp = self.get_clock().now().to_msg()
                zero.header.frame_id = self._command_frame
            self._out.publish(zero)

    def cleanup(self) -> None:
        """Drop the topics, timers and tables (a table still loading is dropped when done)."""
        self._active = False
        for handle in self._topics:
            if isinstance(handle, Timer):
                self.destroy_timer(handle)
            elif isinstance(handle, Subscription):
                self.destroy_subscription(handle)
            else:
                self.destroy_publisher(handle)
        self._topics = []
        with self._lock:
            self._generation += 1
            self.cfg = self.problem = self.settings = self.shield = None

    # -- tables ---------------------------------------------------------------------------
    def _load_tables(self, cfg: ReachConfig, problem: str, generation: int) -> None:
        """Build the model, load the table from the cache or compute it, hand it over."""
        try:
            t0 = time.perf_counter()
            model = build_model(cfg)
            cache = TableCache(cfg["cache_dir"] or None, log=self.get_logger().warning)
            key = table_key(model, problem)
            table = cache.load(problem, key, model.safe_mask, model.target_mask,
                               cfg["horizon"], model.system.n_actions)
            source = "cache"
            if table is None:
                table = solve(model, problem)
                cache.store(problem, key, table)
                source = "computed"
            tables = ShieldTables(table, OneStep(model.kernel), model.system.actions)
            with self._lock:
                if generation != self._generation:
                    return
                self.shield.set_tables(tables)
            self.get_logger().info(f"shield ready: {problem} ({source}) in "
                                   f"{time.perf_counter() - t0:.2f} s")
        except Exception as exc:  # noqa: BLE001 - the shield keeps answering zero velocity
            with self._lock:
                if generation != self._generation:
                    return
                self.tables_error = f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"shield tables failed: {self.tables_error}; every command "
                                    "gets zero velocity")

    # -- callbacks ------------------------------------------------------------------------
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, msg) -> None:
        header = msg.header
        pose = msg.pose.pose if isinstance(msg, (PoseWithCovarianceStamped, Odometry)) \
            else msg.pose
        self._pose_received = self._now()
        stamp = header.stamp.sec + header.stamp.nanosec * 1e-9
        reason = None
        if header.frame_id.lstrip("/") != self.frame_id.lstrip("/"):
            reason = f"pose in frame '{header.frame_id}', expected '{self.frame_id}'"
        else:
            p = pose.position
            if not all(math.isfinite(v) for v in (p.x, p.y, p.z)):
                reason = "pose position not finite"
            else:
                try:
                    yaw = pose_yaw(pose.orientation)
                except PlanError as exc:
                    reason = f"pose orientation unusable: {exc}"
        with self._lock:
            if self.shield is None:
                return
            if reason is None:
                self.shield.set_pose(p.x, p.y, yaw, stamp)
            else:
                self.shield.reject_pose(reason)
        if reason is not None:
            self._warn(f"shield: {reason}; commands get zero velocity")

    def _on_cmd(self, msg) -> None:
        if self.stamped:
            self._command_frame = msg.header.frame_id
        twist = msg.twist if self.stamped else msg
        lin, ang = twist.linear, twist.angular
        others = all(math.isfinite(v) for v in (lin.y, lin.z, ang.x, ang.y))
        cmd = Command(lin.x, ang.z, others)
        with self._lock:
            if self.shield is None:
                return
            out = (self.shield.filter(cmd, self._now()) if self._active
                   else self.shield.halt("inactive"))
        reply = type(msg)()
        if self.stamped:
            reply.header = msg.header
            target = reply.twist
        else:
            target = reply
        target.linear.x = float(out.v)
        target.angular.z = float(out.omega)
        self._out.publish(reply)
        if out.kind == "stopped":
            self._warn(f"shield: zero velocity: {out.reason}")

    # -- state ----------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The ~/state message's content (docs/node.md, "Shield")."""
        with self._lock:
            sh = self.shield
            if sh is None:
                return {"ready": False, "active": False, "error": "not configured"}
            out = sh.last
            ep = sh.episode
            counts = {k: sh.events.get(k, 0) for k in ("passed", "modified", "stopped",
                                                          "episodes", "episode_ends")}
            value_now = None
            if sh.tables is not None and sh.pose is not None:
                cell = sh.tables.cell_index(*sh.pose[:3])
                if cell >= 0:
                    value_now = sh.tables.value(cell, min(sh.settings.horizon,
                                                          sh.tables.table.horizon))
            return {
                "ready": sh.tables is not None,
                "active": self._active,
                "error": self.tables_error,
                "problem": self.problem,
                "rule": sh.settings.rule,
                "threshold": sh.settings.threshold,
                "horizon": sh.settings.horizon,
                "value": value_now,
                "value_lower": None,  # unicycle tables carry no certified V_low
                "pose": None if sh.pose is None else list(sh.pose[:3]),
                "pose_age": None if sh.pose is None else self._now() - sh.pose[3],
                "pose_problem": sh.pose_problem,
                "last": None if out is None else {
                    "kind": out.kind, "reason": out.reason, "q": out.q, "q_sent": out.q_out,
                    "v": out.v, "omega": out.omega, "intervened": out.kind != "passed"},
                "budget": None if ep is None else ep.budget,
                "steps_left": None if ep is None else ep.steps_left,
                "admitted": None if ep is None else ep.admitted,
                "start_value": None if ep is None else ep.start_value,
                "counts": counts,
            }

    def _publish_state(self) -> None:
        self._state.publish(String(data=json.dumps(self.state())))

    def _publish_diagnostics(self) -> None:
        s = self.state()
        status = DiagnosticStatus(name=f"{self.get_name()}: shield", hardware_id="reach_ros")
        if not s["ready"]:
            status.level, status.message = DiagnosticStatus.WARN, "tables not ready"
            if s["error"]:
                status.level, status.message = DiagnosticStatus.ERROR, s["error"]
        elif not s["active"]:
            status.level, status.message = DiagnosticStatus.WARN, "inactive: zero velocity"
        else:
            status.level, status.message = DiagnosticStatus.OK, "OK: shielding"
        if "counts" not in s:
            values = {}
        else:
            values = {**{f"commands_{k}": v for k, v in s["counts"].items()},
                      "pose_age": "n/a" if s["pose_age"] is None else f"{s['pose_age']:.3f}",
                      "rule": s["rule"], "threshold": f"{s['threshold']:g}",
                      "horizon": str(s["horizon"]),
                      "last_reason": "" if s["last"] is None else s["last"]["reason"]}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag.publish(msg)

    # -- life -----------------------------------------------------------------------------
    def spin(self) -> None:
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        try:
            executor.spin()
        finally:
            executor.shutdown()

    def close(self) -> None:
        self.destroy_node()


class ShieldNode(ShieldServing, Node):
    """The plain shield: configured and active from start-up (module docstring)."""

    def __init__(self, files: tuple[str, Path] | None = None):
        Node.__init__(self, NODE_NAME)
        self._init_shield(files, strict=True)
        self.configure()
        self.activate()


def check_files(argv: Sequence[str], strict: bool = True) -> tuple[str, Path] | None:
    """Check each ``--params-file`` (table schema and shield parameters; without ``strict``
    only the shield parameters' names); (source, base)."""
    args = ros_args(argv)
    files = [Path(args[i + 1]) for i, a in enumerate(args[:-1]) if a == "--params-file"]
    if not files:
        return None
    node = NODE_NAME
    for i, a in enumerate(args[:-1]):
        if a in ("-r", "--remap"):
            lhs, _, rhs = args[i + 1].partition(":=")
            if lhs.split(":")[-1] == "__node" and rhs:
                node = rhs
    base = files[-1].resolve().parent
    for path in files:
        split_params_file(path, node, strict)
    source = str(files[0]) if len(files) == 1 else ", ".join(str(f) for f in files)
    return source, base


def run_shield(make, argv: Sequence[str] | None, name: str, strict: bool = True) -> int:
    """Run a shield (:func:`reach_ros.ros.runner.run_executable`). ``strict``: a refused
    value ends the start-up (the plain shield); the managed one passes False and fails
    ``configure`` instead."""
    return run_executable(make, argv, name, lambda args: check_files(args, strict),
                          (ConfigError, ValueError))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``reach_shield``; 0, or 2 on a bad start-up (the reason on stderr)."""
    return run_shield(ShieldNode, argv, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())

"""numpy <-> ROS messages: OccupancyGrid, Float32MultiArray, Path, MarkerArray, quaternions.

Layouts follow docs/design.md, section 3: an array over the grid is shaped (rows = y, cols = x) and
``OccupancyGrid.data[i * width + j]`` is its cell (i, j); ``info.origin`` is the lower-left
corner of cell (0, 0). Orientations are yaw (from +x, counter-clockwise) as quaternions about z.
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Vector3
from nav_msgs.msg import MapMetaData, OccupancyGrid, Path
from std_msgs.msg import ColorRGBA, Float32MultiArray, Header, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from ..core.grid import Grid
from ..limits import SizeError, check_map_size
from ..mapio import OccupancyMap
from .guard import clip
from .plan import PlanPoint

#: label of the leading (size 1) dimension of ``values``: ``horizon=<h>``
HORIZON_LABEL = "horizon="
#: how far from 1 the norm of a map origin's quaternion may be
QUATERNION_TOL = 1e-3
#: how far from the identity (per component of the unit quaternion, and in yaw) a map
#: origin's orientation may be
ROTATION_TOL = 1e-6


class InputError(ValueError):
    """A message from a client that cannot be used; the text says why."""


def _bare(cls):
    """An uninitialised message whose fields the caller sets, every one, through the public
    setters: skips the generated ``__init__``'s eagerly built default sub-messages, which
    dominate the cost of building nested messages such as a Path (about 2x faster). Falls
    back to the plain constructor where a generator lacks ``_check_fields``."""
    if "_check_fields" not in getattr(cls, "__slots__", ()):
        return cls()
    msg = cls.__new__(cls)
    msg._check_fields = False
    return msg


def _time(ns: int) -> Time:
    t = _bare(Time)
    t.sec = ns // 1_000_000_000
    t.nanosec = ns % 1_000_000_000
    return t


def _point(x: float, y: float) -> Point:
    p = _bare(Point)
    p.x = x
    p.y = y
    p.z = 0.0
    return p


def _pose(x: float, y: float, q: Quaternion) -> Pose:
    pose = _bare(Pose)
    pose.position = _point(x, y)
    pose.orientation = q
    return pose


def time_msg(seconds: float) -> Time:
    """A builtin_interfaces/Time from seconds (non-negative)."""
    ns = max(0, int(round(seconds * 1e9)))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def time_seconds(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def yaw_quaternion(yaw: float) -> Quaternion:
    """Rotation by ``yaw`` about +z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def quaternion_yaw(q: Quaternion) -> float:
    """Yaw (rotation about +z) of a quaternion, in (-pi, pi]."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def map_info(grid: Grid, stamp: Time) -> MapMetaData:
    """MapMetaData of a 2-D grid with square cells."""
    info = MapMetaData()
    info.map_load_time = stamp
    info.resolution = float(grid.resolution[0])
    info.width, info.height = (int(c) for c in grid.counts)
    info.origin.position.x, info.origin.position.y = (float(o) for o in grid.origin)
    info.origin.orientation.w = 1.0
    return info


def grid_from_info(info: MapMetaData) -> Grid:
    """The Grid of an OccupancyGrid's metadata (origin orientation ignored)."""
    res = float(info.resolution)
    return Grid((info.origin.position.x, info.origin.position.y), (res, res),
                (int(info.width), int(info.height)))


def occupancy_grid(data: np.ndarray, grid: Grid, frame_id: str, stamp: Time) -> OccupancyGrid:
    """An OccupancyGrid of int8 ``data`` shaped (rows, cols) on ``grid``."""
    data = np.ascontiguousarray(data, np.int8)
    if data.shape != grid.shape:
        raise ValueError(f"data shape {data.shape} does not match grid {grid.shape}")
    msg = OccupancyGrid()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.info = map_info(grid, stamp)
    msg.data = array.array("b", data.tobytes())
    return msg


def empty_grid(frame_id: str) -> OccupancyGrid:
    """The "not ready / no map" answer: width = height = 0, no data."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame_id
    return msg


def values_msg(values: np.ndarray, horizon: int,
               labels: Sequence[str] = ("y", "x")) -> Float32MultiArray:
    """V at one horizon: layout ``horizon=<h>`` (size 1) x one dimension per array axis,
    labelled ``labels`` (``y`` (rows) x ``x`` (cols); ``yaw`` x ``y`` x ``x`` on a heading
    table), strides of the C-order array."""
    v = np.ascontiguousarray(values, np.float32)
    if len(labels) != v.ndim:
        raise ValueError(f"{len(labels)} labels for a {v.ndim}-D values array")
    msg = Float32MultiArray()
    dims = [MultiArrayDimension(label=f"{HORIZON_LABEL}{int(horizon)}", size=1, stride=v.size)]
    for axis, label in enumerate(labels):
        dims.append(MultiArrayDimension(label=label, size=v.shape[axis],
                                        stride=int(np.prod(v.shape[axis:]))))
    msg.layout.dim = dims
    msg.layout.data_offset = 0
    msg.data = array.array("f", v.tobytes())
    return msg


def values_from_msg(msg: Float32MultiArray) -> tuple[np.ndarray, int]:
    """Inverse of :func:`values_msg`: the array (rows, cols), or (yaw, rows, cols), and its
    horizon."""
    dims = msg.layout.dim
    if len(dims) not in (3, 4) or not dims[0].label.startswith(HORIZON_LABEL):
        raise ValueError("not a reach_ros values message (expected horizon x [yaw x] y x x "
                         "layout)")
    horizon = int(dims[0].label[len(HORIZON_LABEL):])
    shape = tuple(int(d.size) for d in dims[1:])
    data = np.asarray(msg.data, np.float32)[msg.layout.data_offset:]
    return data[: int(np.prod(shape))].reshape(shape), horizon


def path_msg(
    points: Sequence[PlanPoint], frame_id: str, start_ns: int, step_ns: int
) -> Path:
    """A Path through ``points`` (x, y, yaw or None), stamped ``step_ns`` apart from
    ``start_ns``; a point without yaw gets the identity orientation."""
    identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    quats: dict[float | None, Quaternion] = {None: identity}
    poses = []
    for i, (x, y, yaw) in enumerate(points):
        q = quats.get(yaw)
        if q is None:
            q = quats[yaw] = yaw_quaternion(yaw)
        header = _bare(Header)
        header.stamp = _time(start_ns + i * step_ns)
        header.frame_id = frame_id
        pose = _bare(PoseStamped)
        pose.header = header
        pose.pose = _pose(float(x), float(y), q)
        poses.append(pose)
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = _time(start_ns)
    msg.poses = poses
    return msg


def policy_markers(
    policy: np.ndarray | None,
    yaws: np.ndarray,
    values: np.ndarray,
    grid: Grid,
    frame_id: str,
    stamp: Time,
    namespace: str,
    max_markers: int = 1024,
    lengths: np.ndarray | None = None,
) -> MarkerArray:
    """Arrows of the optimal yaw at cell centres (a DELETEALL first clears old arrows).

    ``policy`` holds action indices (rows, cols) (-1: no arrow), or None for no arrows at all;
    ``yaws`` is each action's arrow direction; arrows are coloured from red (V = 0) to green
    (V = 1); at most ``max_markers`` cells are drawn (an even stride over rows and columns on
    larger grids). Arrows are 0.8 cells long, or with ``lengths`` (metres per action) that
    long, at least 0.2 cells (an action that does not move still shows).
    """
    clear = Marker()
    clear.header.frame_id = frame_id
    clear.header.stamp = stamp
    clear.ns = namespace
    clear.action = Marker.DELETEALL
    markers = [clear]
    if policy is not None:
        rows, cols = policy.shape
        stride = max(1, math.ceil(math.sqrt(rows * cols / max_markers)))
        res = float(grid.resolution[0])
        scale = Vector3(x=0.8 * res * stride, y=0.15 * res * stride, z=0.15 * res * stride)
        lifetime = Duration()
        header = Header(stamp=stamp, frame_id=frame_id)
        sub = policy[::stride, ::stride]
        ii, jj = np.nonzero(sub >= 0)
        xs = grid.origin[0] + (jj * stride + 0.5) * grid.resolution[0]
        ys = grid.origin[1] + (ii * stride + 0.5) * grid.resolution[1]
        acts = sub[ii, jj]
        vals = np.clip(values[::stride, ::stride][ii, jj], 0.0, 1.0)
        template = Marker(header=header, ns=namespace, type=Marker.ARROW, action=Marker.ADD,
                          scale=scale, lifetime=lifetime)
        shared = [(name, getattr(template, name)) for name in Marker.get_fields_and_field_types()
                  if name not in ("id", "pose", "color")]
        for k in range(len(acts)):
            m = _bare(Marker)
            for name, value in shared:
                setattr(m, name, value)
            m.id = int(ii[k] * sub.shape[1] + jj[k])
            m.pose = _pose(float(xs[k]), float(ys[k]), yaw_quaternion(float(yaws[acts[k]])))
            if lengths is not None:
                m.scale = Vector3(x=max(float(lengths[acts[k]]), 0.2 * res), y=scale.y,
                                  z=scale.z)
            m.color = ColorRGBA(r=float(1.0 - vals[k]), g=float(vals[k]), b=0.0, a=1.0)
            markers.append(m)
    out = MarkerArray()
    out.markers = markers
    return out


def occupancy_from_msg(msg: OccupancyGrid, frame_id: str,
                       max_cells: int | None = None) -> OccupancyMap:
    """An OccupancyMap from a client's OccupancyGrid, or :class:`InputError` saying why not
    (a map of more than ``max_cells`` cells is refused before its data is converted)."""
    info = msg.info
    if msg.header.frame_id not in ("", frame_id):
        raise InputError(f"map frame_id {clip(msg.header.frame_id)} is not the node's frame "
                         f"{frame_id!r}")
    width, height, n = int(info.width), int(info.height), len(msg.data)
    if width < 1 or height < 1:
        raise InputError(f"map size {width} x {height} is empty")
    if max_cells is not None:
        try:
            check_map_size((width, height), max_cells)
        except SizeError as exc:
            raise InputError(str(exc)) from None
    if width * height != n:
        raise InputError(f"map width x height = {width} x {height} = {width * height} differs "
                         f"from the data length {n}")
    res = float(info.resolution)
    if not (math.isfinite(res) and res > 0):
        raise InputError(f"map resolution must be positive and finite, got {res}")
    pos, q = info.origin.position, info.origin.orientation
    if not all(math.isfinite(v) for v in (pos.x, pos.y, q.x, q.y, q.z, q.w)):
        raise InputError("map origin is not finite")
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if abs(norm - 1.0) > QUATERNION_TOL:
        raise InputError(f"map origin orientation is not a unit quaternion (norm {norm:g}; "
                         "the identity is w = 1)")
    if abs(q.x) / norm > ROTATION_TOL or abs(q.y) / norm > ROTATION_TOL:
        raise InputError(f"map origin orientation (x {q.x:g}, y {q.y:g}, z {q.z:g}, w {q.w:g}) "
                         "is not a rotation about z (a tilted or mirrored map); only the "
                         "identity is supported")
    if abs(quaternion_yaw(q)) > ROTATION_TOL:
        raise InputError(f"map origin is rotated by yaw {quaternion_yaw(q):g} rad (only "
                         "yaw = 0 is supported)")
    data = np.array(msg.data, dtype=np.int8).reshape(height, width)
    if np.all(data < 0):
        raise InputError("map is entirely unknown (-1)")
    if np.any((data > 100) | (data < -1)):
        raise InputError("map data outside -1..100")
    grid = Grid((pos.x, pos.y), (res, res), (width, height))
    return OccupancyMap(data.copy(), grid)

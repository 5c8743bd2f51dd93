"""ROS 1 (``.bag``) and ROS 2 (a bag folder, or its ``.db3`` / ``.mcap`` file) recordings, read and written
through ``rosbags`` (pure Python: no ROS install).

Read by message type, each role from one topic (found by type, or named with ``topics={"gps": "/fix"}``):

============  =====================================================================================
role          message types
============  =====================================================================================
gps           ``sensor_msgs/NavSatFix`` (fixes with status NO_FIX are dropped and counted; the
              horizontal standard deviation from ``position_covariance`` where its type is known)
imu           ``sensor_msgs/Imu`` (yaw from the orientation, NaN where ``orientation_covariance[0]``
              is -1, i.e. not given; yaw rate from ``angular_velocity.z``)
pose          ``nav_msgs/Odometry`` (its twist gives the speed), ``geometry_msgs/PoseStamped``,
              ``geometry_msgs/PoseWithCovarianceStamped`` -- in the CRS the caller names, or
              the one the poses' ``header.frame_id`` names as ``EPSG:<code>`` (``write_bag`` writes it so)
============  =====================================================================================

Times are the messages' header stamps (the bag's receive time where a stamp is zero), in seconds.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tridentnet.errors import TridentError
from tridentnet.recordings.recording import Recording, Stream, empty

ROLES: dict[str, tuple[str, ...]] = {
    "gps": ("sensor_msgs/msg/NavSatFix",),
    "imu": ("sensor_msgs/msg/Imu",),
    "pose": ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped"),
}
TOPICS = {"gps": "/gps/fix", "imu": "/imu/data", "pose": "/localization/odometry"}  # what write_bag names them
NO_FIX = -1
CRS_FRAME = re.compile(r"EPSG:\d{4,6}")  # a pose frame_id naming its CRS, as write_bag writes it


def is_bag(path: Path) -> bool:
    return path.suffix in (".bag", ".db3", ".mcap") or (path.is_dir() and (path / "metadata.yaml").exists())


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _bag_root(path: Path) -> Path:
    """A ROS 2 bag is its folder (metadata.yaml beside the .db3 / .mcap); a lone .db3 / .mcap is read alone."""
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").exists():
        return path.parent
    return path


def _stamp(msg: Any, bag_ns: int) -> float:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is not None and (stamp.sec or stamp.nanosec):
        return float(stamp.sec + stamp.nanosec * 1e-9)
    return bag_ns * 1e-9


def _yaw(q: Any) -> float:
    """The yaw of quaternion ``q`` of any length (the form below is unchanged when q is scaled: a non-unit
    quaternion means the rotation of its unit one); NaN for one of (near) zero length, which is no rotation."""
    norm = q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z
    if not norm > 1e-12:
        return float("nan")
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z))


def _count(dropped: dict[str, int], reason: str) -> None:
    dropped[reason] = dropped.get(reason, 0) + 1


def _pick(connections: list[Any], role: str, topics: Mapping[str, str], path: Path) -> Any | None:
    listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in connections) or "none"
    if role in topics:
        found = [c for c in connections if c.topic == topics[role]]
        if not found:
            raise TridentError(f"{path}: no topic {topics[role]!r} for {role}; the bag has: {listing}")
        if found[0].msgtype not in ROLES[role]:
            raise TridentError(f"{path}: topic {topics[role]!r} is {found[0].msgtype}, not one of "
                               f"{', '.join(ROLES[role])} ({role})")
        return found[0]
    found = [c for c in connections if c.msgtype in ROLES[role]]
    if len({c.topic for c in found}) > 1:
        names = ", ".join(sorted({c.topic for c in found}))
        raise TridentError(f"{path}: several {role} topics ({names}); choose one (topics: {role}=TOPIC)")
    return found[0] if found else None


def read_bag(path: str | Path, *, topics: Mapping[str, str] | None = None, crs: str | None = None,
             name: str | None = None) -> Recording:
    """A bag's GPS, IMU, localisation poses and speed (see the module's table). ``crs``: the poses' CRS."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    topics = dict(topics or {})
    unknown = set(topics) - set(ROLES)
    if unknown:
        raise TridentError(f"topics: unknown role {sorted(unknown)[0]!r}; the roles are {', '.join(ROLES)}")
    if not path.exists():
        raise TridentError(f"{path}: no such recording")
    rows: dict[str, list[Row]] = {"gps": [], "imu": [], "pose": [], "speed": []}
    dropped: dict[str, int] = {}
    frames: list[str] = []  # the first pose's frame_id: ours name the poses' CRS there (write_bag)
    try:
        with AnyReader([_bag_root(path)], default_typestore=_typestore()) as reader:
            chosen = {role: _pick(list(reader.connections), role, topics, path) for role in ROLES}
            if chosen["gps"] is None and chosen["pose"] is None:
                listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"
                raise TridentError(f"{path}: no NavSatFix and no pose topic; the bag has: {listing}")
            wanted = [c for c in chosen.values() if c is not None]
            for conn, bag_ns, raw in reader.messages(connections=wanted):
                msg: Any = reader.deserialize(raw, conn.msgtype)
                t = _stamp(msg, bag_ns)
                if conn is chosen["gps"]:
                    _gps_row(msg, t, rows["gps"], dropped)
                elif conn is chosen["imu"]:
                    _imu_row(msg, t, rows["imu"], dropped)
                else:
                    _pose_rows(msg, conn.msgtype, t, rows, dropped, frames)
    except TridentError:
        raise
    except Exception as err:  # rosbags' own errors (a truncated file, a bad header) and what they wrap
        raise TridentError(f"{path}: not a readable bag ({type(err).__name__}: "
                           f"{str(err).splitlines()[0] if str(err) else 'no detail'})") from None
    sources = {role: (conn.topic if conn is not None else "") for role, conn in chosen.items()}
    sources["speed"] = sources["pose"] if rows["speed"] else ""

    def stream(role: str, columns: int) -> Stream:
        if not rows[role]:
            return empty(columns, sources[role])
        data = np.asarray(rows[role], np.float64)
        return Stream(data[:, 0], data[:, 1:], sources[role])

    if crs is None and frames and CRS_FRAME.fullmatch(frames[0]):
        crs = frames[0]  # a bag of ours (or one that says its CRS the same way): no --crs needed
    return Recording(name or path.stem, gps=stream("gps", 3), pose=stream("pose", 3), imu=stream("imu", 2),
                     speed=stream("speed", 1), crs=crs if rows["pose"] else None, dropped=dropped).check()


Row = tuple[float, ...]


def _gps_row(msg: Any, t: float, rows: list[Row], dropped: dict[str, int]) -> None:
    """A NavSatFix as (t, lat, lon, horizontal std); one without a fix is counted, not kept."""
    if msg.status.status == NO_FIX:
        _count(dropped, "gps: no fix")
        return
    cov = np.asarray(msg.position_covariance, np.float64)
    std = float(np.sqrt((cov[0] + cov[4]) / 2)) if msg.position_covariance_type > 0 else np.nan
    rows.append((t, msg.latitude, msg.longitude, std))


def _imu_row(msg: Any, t: float, rows: list[Row], dropped: dict[str, int]) -> None:
    """An Imu message as (t, yaw, yaw rate); an orientation it does not know (covariance -1) is NaN."""
    known = msg.orientation_covariance[0] != -1
    yaw = _yaw(msg.orientation) if known else np.nan
    if known and not np.isfinite(yaw):
        _count(dropped, "imu: a zero-length orientation quaternion (its heading; the rate kept)")
    rows.append((t, yaw, msg.angular_velocity.z))


def _pose_rows(msg: Any, msgtype: str, t: float, rows: dict[str, list[Row]], dropped: dict[str, int],
               frames: list[str]) -> None:
    """A pose (or an Odometry's pose and speed) as (t, x, y, yaw) and (t, speed); the first one's frame_id kept."""
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    yaw = _yaw(pose.orientation)
    if not np.isfinite(yaw):
        _count(dropped, "pose: a zero-length orientation quaternion")
        return
    rows["pose"].append((t, pose.position.x, pose.position.y, yaw))
    if not frames:
        frames.append(str(getattr(getattr(msg, "header", None), "frame_id", "")))
    if msgtype == "nav_msgs/msg/Odometry":
        v = msg.twist.twist.linear
        rows["speed"].append((t, float(np.hypot(v.x, v.y))))


def write_bag(path: str | Path, recording: Recording, *, ros1: bool = False, storage: str = "mcap") -> None:
    """``recording`` as a bag at ``path`` (ROS 2: a new folder with ``storage`` "mcap" or "sqlite3"; ROS 1: a
    ``.bag`` file): NavSatFix on /gps/fix, Imu on /imu/data, Odometry (pose and speed) on
    /localization/odometry, each stamped with its own time."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _typestore()
    types = store.types
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Quaternion, Vector3 = types["geometry_msgs/msg/Quaternion"], types["geometry_msgs/msg/Vector3"]

    def header(t: float, frame: str) -> Any:
        sec = int(np.floor(t))
        return Header(stamp=Time(sec=sec, nanosec=round((t - sec) * 1e9)), frame_id=frame)

    def quat(yaw: float) -> Any:
        return Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))

    messages: list[tuple[float, str, Any]] = []
    nav, status = types["sensor_msgs/msg/NavSatFix"], types["sensor_msgs/msg/NavSatStatus"]
    for t, (lat, lon, std) in zip(recording.gps.t, recording.gps.values, strict=True):
        known = np.isfinite(std)
        cov = np.diag([std * std if known else 0.0] * 2 + [(2 * std) ** 2 if known else 0.0])
        messages.append((t, TOPICS["gps"], nav(header=header(t, "gps"), status=status(status=0, service=1),
                                               latitude=float(lat), longitude=float(lon), altitude=0.0,
                                               position_covariance=cov.reshape(-1),
                                               position_covariance_type=2 if known else 0)))
    imu = types["sensor_msgs/msg/Imu"]
    zeros = np.zeros(9)
    for t, (yaw, rate) in zip(recording.imu.t, recording.imu.values, strict=True):
        ocov = zeros.copy() if np.isfinite(yaw) else np.array([-1.0, *[0.0] * 8])
        messages.append((t, TOPICS["imu"], imu(header=header(t, "imu"), orientation=quat(yaw if np.isfinite(yaw)
                                                                                          else 0.0),
                                               orientation_covariance=ocov,
                                               angular_velocity=Vector3(x=0.0, y=0.0, z=float(rate)),
                                               angular_velocity_covariance=zeros.copy(),
                                               linear_acceleration=Vector3(x=0.0, y=0.0, z=0.0),
                                               linear_acceleration_covariance=zeros.copy())))
    odom = types["nav_msgs/msg/Odometry"]
    pose_cov, twist_cov = types["geometry_msgs/msg/PoseWithCovariance"], types["geometry_msgs/msg/TwistWithCovariance"]
    point, pose_t, twist_t = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Pose"], \
        types["geometry_msgs/msg/Twist"]
    speed = np.interp(recording.pose.t, recording.speed.t, recording.speed.values[:, 0]) if len(recording.speed) \
        else np.zeros(len(recording.pose))
    pose_frame = recording.crs or "map"  # the poses' CRS where known (EPSG:...): read_bag takes it from there
    for t, (x, y, yaw), v in zip(recording.pose.t, recording.pose.values, speed, strict=True):
        pose = pose_t(position=point(x=float(x), y=float(y), z=0.0), orientation=quat(float(yaw)))
        twist = twist_t(linear=Vector3(x=float(v), y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.0))
        messages.append((t, TOPICS["pose"], odom(header=header(t, pose_frame), child_frame_id="base_link",
                                                 pose=pose_cov(pose=pose, covariance=np.zeros(36)),
                                                 twist=twist_cov(twist=twist, covariance=np.zeros(36)))))
    messages.sort(key=lambda m: m[0])
    msgtype = {TOPICS["gps"]: nav.__msgtype__, TOPICS["imu"]: imu.__msgtype__, TOPICS["pose"]: odom.__msgtype__}
    path = Path(path)
    if ros1:
        with Writer1(path) as w1:
            conns = {topic: w1.add_connection(topic, kind, typestore=store) for topic, kind in msgtype.items()}
            for t, topic, msg in messages:
                w1.write(conns[topic], round(t * 1e9), store.serialize_ros1(msg, msgtype[topic]))
        return
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=8, storage_plugin=plugin) as w2:
        conns = {topic: w2.add_connection(topic, kind, typestore=store) for topic, kind in msgtype.items()}
        for t, topic, msg in messages:
            w2.write(conns[topic], round(t * 1e9), store.serialize_cdr(msg, msgtype[topic]))

"""rosbag2 (MCAP) bags with the pure-Python `rosbags`: writing, and reading with clear errors.

Bags are written as MCAP with zstd-compressed chunks (ros2 bag play reads them on a
robot) and carry their message definitions, so rosbags' AnyReader opens them with
no extra set-up.  A bag is written under a temporary name and renamed when it is
complete: a crash never leaves a half-written bag under the final name.
"""

from __future__ import annotations

import functools
import os
import shutil
from pathlib import Path

from .errors import ConfigError, InputError

_HERE = Path(__file__).resolve().parent


def cbc_msg_dir() -> Path:
    """Directory of cbc_msgs' .msg files (source tree, else the installed share/)."""
    src = _HERE.parent.parent / "cbc_msgs" / "msg"
    if src.is_dir():
        return src
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("cbc_msgs")) / "msg"


@functools.lru_cache(maxsize=1)
def typestore():
    """ROS 2 Jazzy typestore with the cbc_msgs types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(cbc_msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"cbc_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def ros_type_name(msg_or_cls) -> str:
    """'cbc_msgs/msg/SwarmState' for an rclpy message (class or instance)."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    pkg = cls.__module__.split(".")[0]
    return f"{pkg}/msg/{cls.__name__}"


class BagWriter:
    """Write a bag under a temporary name; `close()` renames it into place.

    `write_msg` takes rclpy messages (serialised with rclpy.serialization, no node
    needed); `write_raw` takes CDR bytes as received by a raw subscription.
    """

    def __init__(self, path: Path | str, overwrite: bool = False) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise ConfigError("--out", str(self.path), "a bag path that does not exist yet (or pass --overwrite)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # The storage file is named after the bag directory, so the temporary bag is a
        # directory of the final name inside a temporary parent.
        self._tmp_parent = self.path.with_name(f".{self.path.name}.partial-{os.getpid()}")
        shutil.rmtree(self._tmp_parent, ignore_errors=True)
        self._tmp_parent.mkdir()
        self._tmp = self._tmp_parent / self.path.name
        self._writer = Writer(self._tmp, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._connections = {}
        self._overwrite = overwrite
        self.count = 0

    def connection(self, topic: str, msgtype: str):
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=typestore())
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise ConfigError("topic", topic, f"one type per topic (has {conn.msgtype}, got {msgtype})")
        return conn

    def write_raw(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        self._writer.write(self.connection(topic, msgtype), int(stamp_ns), data)
        self.count += 1

    def write_msg(self, topic: str, stamp_ns: int, msg) -> None:
        from rclpy.serialization import serialize_message
        self.write_raw(topic, ros_type_name(msg), stamp_ns, serialize_message(msg))

    def close(self) -> Path:
        self._writer.close()
        if self.path.exists() and self._overwrite:
            shutil.rmtree(self.path)
        os.replace(self._tmp, self.path)
        shutil.rmtree(self._tmp_parent, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        try:
            self._writer.close()
        except Exception:
            pass
        shutil.rmtree(self._tmp_parent, ignore_errors=True)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def open_bag(path: Path | str):
    """An opened rosbags AnyReader; an unreadable bag raises InputError naming it."""
    from rosbags.highlevel import AnyReader
    path = Path(path)
    if not path.exists():
        raise InputError(path, None, "bag not found")
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
    except Exception as exc:
        raise InputError(path, None, f"not a readable rosbag2 bag ({exc})") from None
    return reader


def require_topics(reader, path: Path | str, needed: dict) -> None:
    """InputError listing every missing topic: needed = {topic: why}."""
    have = {c.topic for c in reader.connections}
    missing = [f"{t} ({why})" for t, why in needed.items() if t not in have]
    if missing:
        raise InputError(path, "topics", "missing " + "; ".join(missing) +
                         f" (the bag has: {', '.join(sorted(have)) or 'nothing'})")


def read_messages(reader, topics):
    """Yield (topic, stamp_ns, msg) in time order for the given topics."""
    conns = [c for c in reader.connections if c.topic in set(topics)]
    for conn, stamp, raw in reader.messages(connections=conns):
        yield conn.topic, stamp, reader.deserialize(raw, conn.msgtype)

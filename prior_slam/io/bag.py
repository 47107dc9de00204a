"""Reading and writing rosbag2 bags (and reading ROS 1 bags) with rosbags, no ROS needed.

Messages are rosbags dataclasses from the ROS 2 Jazzy typestore; their field names are those of
the rclpy messages, so :mod:`prior_slam.conversions` reads both alike.
"""
from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, get_typestore

from prior_slam.errors import BagError
from prior_slam.io.atomic import refuse_existing

_TYPESTORE = None


def typestore() -> Any:
    """The ROS 2 Jazzy typestore (message classes and CDR (de)serialisation)."""
    global _TYPESTORE  # noqa: PLW0603 (built once, immutable)
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def msg_class(msgtype: str) -> Any:
    """The rosbags dataclass of a message type, e.g. ``'sensor_msgs/msg/LaserScan'``."""
    try:
        return typestore().types[msgtype]
    except KeyError as err:
        msg = f'unknown message type {msgtype!r}'
        raise BagError(msg) from err


class BagReader:
    """Context manager over one bag (rosbag2 sqlite3 / mcap directory, or a ROS 1 .bag file)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._reader: Any = None

    def __enter__(self) -> BagReader:
        from rosbags.highlevel import AnyReader

        if not self.path.exists():
            msg = f'bag {str(self.path)!r} does not exist'
            raise BagError(msg)
        if (self.path.is_file() and self.path.suffix in ('.db3', '.mcap')
                and (self.path.parent / 'metadata.yaml').is_file()):
            # a data file of a rosbag2 bag: read the bag it belongs to, all its split files
            # and its compression (a message-compressed file alone does not decode)
            self.path = self.path.parent
        if self.path.is_dir() and not (self.path / 'metadata.yaml').exists():
            files = sorted(p.name for p in self.path.iterdir()
                           if p.suffix in ('.db3', '.mcap'))
            msg = (f'bag {str(self.path)!r} has no metadata.yaml (a recording still running, '
                   f'or stopped before it was written?)'
                   + (f'; its data file can be read directly: {files[0]}' if len(files) == 1
                      else f'; each of its {len(files)} data files ({", ".join(files)}) can be '
                      f'read directly, one part at a time' if files else
                      '; it holds no .db3 or .mcap file either')
                   + ' (`ros2 bag reindex` rebuilds the metadata on a ROS 2 install)')
            raise BagError(msg)
        try:
            self._reader = AnyReader([self.path], default_typestore=typestore())
            self._reader.open()
        except Exception as err:  # rosbags raises several unrelated types for bad bags
            msg = f'bag {str(self.path)!r} cannot be opened: {err}'
            raise BagError(msg) from err
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> message type."""
        return {c.topic: c.msgtype for c in self._reader.connections}

    @property
    def connections(self) -> list[Any]:
        """The bag's rosbags connections (topic, msgtype, msgcount, recorded QoS in ``ext``)."""
        return list(self._reader.connections)

    @property
    def is_ros1(self) -> bool:
        """True for a ROS 1 bag, whose raw bytes are ROS 1 serialised, not CDR."""
        return not self._reader.is2

    @property
    def storage(self) -> str:
        """'mcap' or 'sqlite3' for a rosbag2 bag (as its metadata says), '' for ROS 1."""
        if not self._reader.is2:
            return ''
        if self.path.is_file():         # a data file read directly: its own format
            return 'mcap' if self.path.suffix == '.mcap' else 'sqlite3'
        meta = self.path / 'metadata.yaml' if self.path.is_dir() else None
        if meta is not None and meta.is_file():
            import yaml

            doc = yaml.safe_load(meta.read_text(encoding='utf-8')) or {}
            info = doc.get('rosbag2_bagfile_information', {}) if isinstance(doc, dict) else {}
            if str(info.get('storage_identifier', '')) == 'mcap':
                return 'mcap'
        return 'sqlite3'

    @property
    def source_typestore(self) -> Any:
        """The typestore built from the bag's own message definitions (decodes its raw bytes)."""
        return self._reader.typestore

    @property
    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for c in self._reader.connections:
            out[c.topic] = out.get(c.topic, 0) + c.msgcount
        return out

    @property
    def start_time(self) -> int:
        return int(self._reader.start_time)

    @property
    def end_time(self) -> int:
        return int(self._reader.end_time)

    def require_topics(self, topics: Iterable[str]) -> None:
        missing = [t for t in topics if t not in self.topics]
        if missing:
            have = ', '.join(sorted(self.topics)) or 'none'
            msg = f'bag {str(self.path)!r} has no topic {missing[0]!r} (topics: {have})'
            raise BagError(msg)

    def raw(self, topics: Iterable[str] | None = None, start: int | None = None,
            stop: int | None = None) -> Iterator[tuple[Any, int, bytes]]:
        """(connection, timestamp ns, raw bytes) in time order."""
        wanted = None if topics is None else set(topics)
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        try:
            yield from self._reader.messages(connections=conns, start=start, stop=stop)
        except Exception as err:
            msg = f'bag {str(self.path)!r} is damaged: {err}'
            raise BagError(msg) from err

    def messages(self, topics: Iterable[str] | None = None, start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[str, int, Any]]:
        """(topic, timestamp ns, decoded message) in time order."""
        for conn, t, raw in self.raw(topics, start, stop):
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except Exception as err:
                m = f'bag {str(self.path)!r}: cannot decode a {conn.msgtype} on {conn.topic!r}: {err}'
                raise BagError(m) from err
            yield conn.topic, t, msg


class BagWriter:
    """Context manager writing a rosbag2 bag; refuses to overwrite an existing path.

    ``storage`` is 'sqlite3' or 'mcap'; ``compress`` applies zstd per message (readable by
    rosbag2 and rosbags).
    """

    def __init__(self, path: str | os.PathLike[str], storage: str = 'sqlite3',
                 compress: bool = True, force: bool = False) -> None:
        from rosbags.rosbag2 import StoragePlugin

        plugins = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
        if storage not in plugins:
            msg = f"bag storage must be 'sqlite3' or 'mcap', got {storage!r}"
            raise BagError(msg)
        self.path = refuse_existing(path, force=False, what='bag') if not force else Path(path)
        self._plugin = plugins[storage]
        self._compress = compress
        self._writer: Any = None
        self._conns: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=self._plugin)
        if self._compress:
            self._writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        self._writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def add_topic(self, topic: str, msgtype: str) -> None:
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype,
                                                             typestore=typestore())

    def write(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        """Serialise a rosbags message and append it (the topic must have been added)."""
        conn = self._conns.get(topic)
        if conn is None:
            m = f'topic {topic!r} was not added to bag {str(self.path)!r}'
            raise BagError(m)
        self._writer.write(conn, int(timestamp_ns), typestore().serialize_cdr(msg, conn.msgtype))

    def write_raw(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        self._writer.write(self._conns[topic], int(timestamp_ns), data)

"""Replay a bag over DDS: reading, timing, /clock and remapping (the engine of bag_player_node).

Every topic of a rosbag2 bag (sqlite3 or mcap) or a ROS 1 bag is published with its own type.
rosbag2 stores the rmw's serialised CDR bytes, so they are published as they are
(``Publisher.publish(bytes)``, rclpy's raw path): no decoding, no copy into Python objects, the
fastest correct path. ROS 1 bytes are converted to CDR with rosbags first (fields that ROS 2
dropped, such as ``Header.seq``, are migrated away).

Timing: a message recorded at ``t`` is published at the wall deadline
``wall0 + (t - t0) / rate``; the player sleeps until that deadline (or a stop). /clock
(rosgraph_msgs/Clock) ticks at ``clock_rate_hz`` of wall time with the bag time of that instant,
never ahead of a message not yet published, so nodes with ``use_sim_time`` see a consistent
clock.

QoS: reliable (it also serves best-effort subscribers); transient_local (latched) for topics the
bag recorded as latched (a transient_local offered profile, or a ROS 1 latching connection) and
for ``latch_topics`` (``/tf_static`` and ``/map`` by default, since bags written without QoS
metadata lose the fact). Latched messages recorded before the start offset are published at the
start, so a player started mid-bag still gives late joiners ``/tf_static`` and the map.
"""
from __future__ import annotations

import importlib
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from prior_slam.errors import BagError, ConfigError
from prior_slam.io.bag import BagReader, typestore

DEFAULT_LATCH_TOPICS = ('/tf_static', '/map')

# Fast DDS carries a message in shared memory only if it fits the writer's segment (512 KiB by
# default); a 640 x 480 depth image (600 KiB) then goes over UDP in fragments that a best-effort
# reader (sensor-data QoS, as camera subscribers use) loses whenever the socket buffer (208 KiB
# by default) overflows: on this machine three images in four. This profile gives SHM a 16 MiB
# segment and keeps UDP on the loopback interface only (so traffic never leaves the host).
_LARGE_DATA_PROFILE = '''<?xml version="1.0" encoding="UTF-8"?>
<!-- prior_slam: shared memory large enough for depth images; UDP on the loopback only -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>prior_slam_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>prior_slam_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      <receiveBufferSize>4194304</receiveBufferSize>
      <sendBufferSize>4194304</sendBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="prior_slam_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>prior_slam_shm</transport_id>
        <transport_id>prior_slam_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
'''
_PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def ensure_large_data_transport(env: dict[str, str] | None = None) -> dict[str, str]:
    """Point Fast DDS at the large-data, loopback-only profile unless the user chose one.

    Only for localhost discovery (the profile would cut a robot off its network otherwise) and
    for Fast DDS (the default RMW); any user profile or other RMW is left alone.
    """
    import hashlib
    import os
    import tempfile
    from pathlib import Path

    from prior_slam.io.atomic import write_text_atomic

    target = os.environ if env is None else env
    if any(target.get(v) for v in _PROFILE_VARS):
        return target  # type: ignore[return-value]
    if target.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST') != 'LOCALHOST':
        return target  # type: ignore[return-value]
    if target.get('ROS_LOCALHOST_ONLY') == '0':
        return target  # type: ignore[return-value]
    if target.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return target  # type: ignore[return-value]
    digest = hashlib.sha256(_LARGE_DATA_PROFILE.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f'prior_slam_fastdds_{digest}.xml'
    if not path.is_file():
        write_text_atomic(path, _LARGE_DATA_PROFILE)
    target['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    return target  # type: ignore[return-value]


def _absolute(name: str, what: str) -> str:
    name = name.strip()
    if not name or name in ('/', '~') or ' ' in name:
        msg = f'{what} must be a topic name, got {name!r}'
        raise ConfigError(msg)
    return name if name.startswith('/') else f'/{name}'


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``["from:=to", ...]`` -> {"/from": "/to"}; relative names are taken from the root."""
    out: dict[str, str] = {}
    for item in items:
        if not item:
            continue
        src, sep, dst = item.partition(':=')
        if not sep or not src.strip() or not dst.strip():
            msg = f"remap must look like 'from:=to', got {item!r}"
            raise ConfigError(msg)
        out[_absolute(src, 'remap source')] = _absolute(dst, 'remap target')
    return out


@dataclass(frozen=True)
class PlayerConfig:
    """What to play and how; checked at construction (ConfigError names the field)."""

    bag: str
    rate: float = 1.0
    start_offset: float = 0.0
    topics: tuple[str, ...] = ()
    remap: dict[str, str] = field(default_factory=dict)
    loop: bool = False
    clock: bool = True
    clock_rate_hz: float = 100.0
    latch_topics: tuple[str, ...] = DEFAULT_LATCH_TOPICS
    wait_for_subscribers: tuple[str, ...] = ()
    wait_timeout: float = 10.0
    ack_timeout: float = 5.0

    def __post_init__(self) -> None:
        if not str(self.bag):
            raise ConfigError("parameter 'bag' must name a bag, got ''")
        checks = (('rate', self.rate, 0.0, False), ('start_offset', self.start_offset, 0.0, True),
                  ('clock_rate_hz', self.clock_rate_hz, 0.0, False),
                  ('wait_timeout', self.wait_timeout, 0.0, True),
                  ('ack_timeout', self.ack_timeout, 0.0, True))
        for name, value, lo, inclusive in checks:
            ok = value == value and (value >= lo if inclusive else value > lo)  # NaN fails
            if not ok or value == float('inf'):
                bound = '>=' if inclusive else '>'
                msg = f'parameter {name!r} must be finite and {bound} {lo}, got {value!r}'
                raise ConfigError(msg)
        object.__setattr__(self, 'topics',
                           tuple(_absolute(t, 'topic') for t in self.topics if t))
        object.__setattr__(self, 'latch_topics',
                           tuple(_absolute(t, 'latch topic') for t in self.latch_topics if t))
        object.__setattr__(self, 'wait_for_subscribers',
                           tuple(_absolute(t, 'topic') for t in self.wait_for_subscribers if t))


def rclpy_message_class(msgtype: str) -> Any:
    """The rclpy class of ``pkg/msg/Name``; BagError when the interface is not installed."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        msg = f'message type {msgtype!r} is not of the form pkg/msg/Name'
        raise BagError(msg)
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError) as err:
        msg = f'message type {msgtype!r} is not installed ({err})'
        raise BagError(msg) from err


def _ros1_converter(reader: BagReader, msgtype: str) -> Callable[[Any], bytes]:
    from rosbags.convert.converter import is_same_wireformat, migrate_bytes

    src, dst = reader.source_typestore, typestore()
    if msgtype not in dst.fielddefs:
        msg = f'message type {msgtype!r} has no ROS 2 definition'
        raise BagError(msg)
    if is_same_wireformat(src, dst, msgtype, msgtype):
        return lambda raw: bytes(dst.ros1_to_cdr(raw, msgtype))
    return lambda raw: bytes(migrate_bytes(src, dst, msgtype, msgtype, {}, raw,
                                           src_is2=False, dst_is2=True))


def _recorded_latched(conn: Any) -> tuple[bool, int]:
    """(latched?, recorded depth) from a connection's rosbag2 QoS or ROS 1 latching flag."""
    ext = conn.ext
    if hasattr(ext, 'latching'):
        return bool(ext.latching), 1
    latched, depth = False, 0
    for qos in getattr(ext, 'offered_qos_profiles', None) or ():
        durability = getattr(getattr(qos, 'durability', None), 'name', '')
        latched = latched or durability == 'TRANSIENT_LOCAL'
        depth = max(depth, int(getattr(qos, 'depth', 0) or 0))
    return latched, depth


@dataclass
class Track:
    """One output topic: its publisher, how raw bytes become CDR, and what was played."""

    topic: str
    out_topic: str
    msgtype: str
    latched: bool
    publisher: Any
    to_cdr: Callable[[Any], bytes]
    count: int = 0


class BagPlayer:
    """Publishes a bag through ``node``; :meth:`start` plays it in a thread, :meth:`stop` ends it.

    ``on_finished`` runs in the playing thread when the bag (or the last loop) ends, not after a
    stop.
    """

    def __init__(self, node: Any, config: PlayerConfig,
                 on_finished: Callable[[], None] | None = None) -> None:
        from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile,
                               ReliabilityPolicy)

        self.node = node
        self.config = config
        self.on_finished = on_finished
        self.skipped: dict[str, str] = {}
        self.error: BaseException | None = None
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reader = BagReader(config.bag).__enter__()
        try:
            if not any(self._reader.counts.values()):
                msg = f'bag {str(config.bag)!r} holds no messages'
                raise ConfigError(msg)
            length = (self._reader.end_time - self._reader.start_time) * 1e-9
            if config.start_offset > length:
                msg = (f"parameter 'start_offset' ({config.start_offset!r} s) is past the end of "
                       f'bag {str(config.bag)!r}, which lasts {length:.3f} s')
                raise ConfigError(msg)
            self.tracks = self._make_tracks(QoSProfile, DurabilityPolicy, HistoryPolicy,
                                            ReliabilityPolicy)
        except BaseException:
            self._reader.__exit__(None, None, None)
            raise
        self._clock_pub = None
        if config.clock:
            from rosgraph_msgs.msg import Clock

            self._clock_msg = Clock()
            self._clock_pub = node.create_publisher(
                Clock, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.start_ns = self._reader.start_time + int(round(config.start_offset * 1e9))
        self.end_ns = self._reader.end_time
        # A bag whose first message is on a topic not played (one /tf_static recorded at
        # time 1 s by a sim-time recording, the rest at wall-clock stamps) would otherwise
        # idle until the played topics begin: start from the first message played.
        played = sorted({tr.topic for tr in self.tracks.values()})
        first = next((t for conn, t, _raw in self._reader.raw(played, start=self.start_ns)
                      if conn.id in self.tracks), None) if played else None
        if first is not None and first > self.start_ns:
            self.start_ns = first

    # -- set-up --------------------------------------------------------------------------------

    def _make_tracks(self, QoSProfile: Any, DurabilityPolicy: Any, HistoryPolicy: Any,  # noqa: N803
                     ReliabilityPolicy: Any) -> dict[int, Track]:
        cfg = self.config
        reader = self._reader
        topics = reader.topics
        missing = [t for t in cfg.topics if t not in topics]
        if missing:
            have = ', '.join(sorted(topics)) or 'none'
            msg = f'bag {cfg.bag!r} has no topic {missing[0]!r} (topics: {have})'
            raise BagError(msg)
        unknown_remaps = [t for t in cfg.remap if t not in topics]
        if unknown_remaps:
            msg = f'remap source {unknown_remaps[0]!r} is not a topic of bag {cfg.bag!r}'
            raise ConfigError(msg)
        by_out: dict[str, Track] = {}
        tracks: dict[int, Track] = {}
        for conn in reader.connections:
            if cfg.topics and conn.topic not in cfg.topics:
                continue
            out = cfg.remap.get(conn.topic, conn.topic)
            if out in by_out:
                track = by_out[out]
                if track.msgtype != conn.msgtype:
                    self._skip(conn.topic, f'{conn.msgtype} on {out!r}, which already carries '
                                           f'{track.msgtype}')
                    continue
                tracks[conn.id] = track
                continue
            try:
                cls = rclpy_message_class(conn.msgtype)
                if reader.is_ros1:
                    to_cdr = _ros1_converter(reader, conn.msgtype)
                else:
                    fmt = getattr(conn.ext, 'serialization_format', 'cdr')
                    if fmt != 'cdr':
                        msg = f'serialization format {fmt!r} is not cdr'
                        raise BagError(msg)
                    to_cdr = bytes
            except BagError as err:
                self._skip(conn.topic, str(err))
                continue
            latched, depth = _recorded_latched(conn)
            latched = latched or conn.topic in cfg.latch_topics or out in cfg.latch_topics
            if latched:
                count = reader.counts.get(conn.topic, 1)
                qos = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                                 depth=max(1, depth, min(count, 100)),
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            else:
                qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(10, depth),
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
            pub = self.node.create_publisher(cls, out, qos)
            track = Track(conn.topic, out, conn.msgtype, latched, pub, to_cdr)
            by_out[out] = track
            tracks[conn.id] = track
        return tracks

    def _skip(self, topic: str, reason: str) -> None:
        """Report once that a topic is not played, and why."""
        if topic not in self.skipped:
            self.skipped[topic] = reason
            self.node.get_logger().warning(f'skipping topic {topic!r}: {reason}')

    # -- playing -------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name='bag_player', daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._reader.__exit__(None, None, None)

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def _run(self) -> None:
        try:
            self._publish_clock(self.start_ns)
            self._wait_for_subscribers()
            first = True
            while not self._stop.is_set():
                self._play_once(first)
                first = False
                if not self.config.loop:
                    break
            self._wait_acked()
        except BaseException as err:  # noqa: BLE001 (reported by the node, never lost)
            # A publish that fails because Ctrl-C / SIGTERM already shut the context down is
            # the shutdown itself, not a playback error.
            if self.node.context.ok():
                self.error = err
        finally:
            done = not self._stop.is_set()
            self.finished.set()
            if done and self.on_finished is not None:
                self.on_finished()

    def _wait_for_subscribers(self) -> None:
        wanted = list(self.config.wait_for_subscribers)
        if not wanted:
            return
        pubs = {tr.out_topic: tr.publisher for tr in self.tracks.values()}
        if self._clock_pub is not None:
            pubs['/clock'] = self._clock_pub
        missing = [t for t in wanted if t not in pubs]
        if missing:
            self.node.get_logger().warning(
                f'wait_for_subscribers: {missing} are not played; not waiting for them')
        deadline = time.monotonic() + self.config.wait_timeout
        while not self._stop.is_set():
            waiting = [t for t in wanted if t in pubs and pubs[t].get_subscription_count() == 0]
            if not waiting:
                return
            if time.monotonic() >= deadline:
                self.node.get_logger().warning(
                    f'no subscriber on {waiting} after {self.config.wait_timeout:g} s; '
                    'playing anyway')
                return
            self._stop.wait(0.02)

    def _publish_clock(self, t_ns: int) -> None:
        if self._clock_pub is None:
            return
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(int(t_ns), 10 ** 9)
        self._clock_pub.publish(self._clock_msg)

    def _publish(self, track: Track, raw: Any) -> None:
        track.publisher.publish(track.to_cdr(raw))
        track.count += 1

    def _play_once(self, first: bool) -> None:
        cfg = self.config
        ids = list(self.tracks)
        topics = sorted({tr.topic for tr in self.tracks.values()})
        if not topics:
            return
        reader = self._reader
        if first and self.start_ns > reader.start_time:
            latched = sorted({tr.topic for tr in self.tracks.values() if tr.latched})
            if latched:
                for conn, _t, raw in reader.raw(latched, stop=self.start_ns):
                    if conn.id in self.tracks:
                        self._publish(self.tracks[conn.id], raw)
        period = 1.0 / cfg.clock_rate_hz
        wall0 = time.monotonic()
        sim0 = self.start_ns
        next_tick = wall0 + period
        last_t = sim0
        for conn, t, raw in reader.raw(topics, start=self.start_ns):
            if conn.id not in ids:
                continue
            deadline = wall0 + (t - sim0) / 1e9 / cfg.rate
            while True:
                if self._stop.is_set():
                    return
                now = time.monotonic()
                if self._clock_pub is not None and next_tick <= deadline:
                    if now < next_tick:
                        self._stop.wait(next_tick - now)
                        continue
                    self._publish_clock(sim0 + int((next_tick - wall0) * cfg.rate * 1e9))
                    next_tick += period
                    while next_tick <= now:  # fell behind: do not burst old ticks
                        next_tick += period
                    continue
                if now < deadline:
                    self._stop.wait(deadline - now)
                    continue
                break
            self._publish(self.tracks[conn.id], raw)
            last_t = t
        self._publish_clock(max(last_t, sim0))

    def _wait_acked(self) -> None:
        """Reliable publishers: wait until subscribers hold every message (bounded)."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + self.config.ack_timeout
        pubs = {id(tr.publisher): tr.publisher for tr in self.tracks.values()}
        if self._clock_pub is not None:
            pubs[id(self._clock_pub)] = self._clock_pub
        for pub in pubs.values():
            left = deadline - time.monotonic()
            if left <= 0 or self._stop.is_set():
                return
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

    # -- reporting -----------------------------------------------------------------------------

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for tr in self.tracks.values():
            out[tr.out_topic] = tr.count
        return out

    def summary(self) -> str:
        """A short table: messages published per topic, and topics skipped."""
        lines = [f'played {sum(self.counts().values())} messages from {self.config.bag}']
        for topic, n in sorted(self.counts().items()):
            src = next(tr.topic for tr in self.tracks.values() if tr.out_topic == topic)
            name = topic if src == topic else f'{topic} (from {src})'
            lines.append(f'  {n:8d}  {name}')
        for topic, reason in sorted(self.skipped.items()):
            lines.append(f'  skipped   {topic}: {reason}')
        return '\n'.join(lines)


def config_from_parameters(values: dict[str, Any]) -> PlayerConfig:
    """PlayerConfig from node parameter values (lists for topics, remap, latch_topics)."""
    return PlayerConfig(
        bag=str(values['bag']), rate=float(values['rate']),
        start_offset=float(values['start_offset']),
        topics=tuple(values.get('topics') or ()),
        remap=parse_remaps(values.get('remap') or ()),
        loop=bool(values['loop']), clock=bool(values['clock']),
        clock_rate_hz=float(values['clock_rate_hz']),
        latch_topics=tuple(values.get('latch_topics') or ()),
        wait_for_subscribers=tuple(values.get('wait_for_subscribers') or ()),
        wait_timeout=float(values['wait_timeout']),
        ack_timeout=float(values['ack_timeout']))


__all__ = ['DEFAULT_LATCH_TOPICS', 'BagPlayer', 'ensure_large_data_transport', 'PlayerConfig', 'Track', 'config_from_parameters',
           'parse_remaps', 'rclpy_message_class']

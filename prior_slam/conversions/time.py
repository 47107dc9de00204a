"""Stamps: builtin_interfaces/Time <-> nanoseconds and seconds."""
from __future__ import annotations

from typing import Any


def stamp_to_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_to_sec(stamp: Any) -> float:
    return stamp_to_ns(stamp) * 1e-9


def ns_to_stamp(ns: int, time_cls: Any) -> Any:
    """A Time message of class ``time_cls`` (rclpy's or rosbags') for ``ns`` nanoseconds."""
    ns = int(ns)
    return time_cls(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

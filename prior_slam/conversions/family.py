"""Message families: build messages the same way for rclpy (live) and rosbags (bags).

``RCLPY.new('sensor_msgs/msg/LaserScan', ranges=array, ...)`` and
``ROSBAGS.new(...)`` take the same field names; fields left out get their defaults (rosbags
dataclasses have none, so they are filled from the typestore's field definitions). Numeric
sequence fields may be given as numpy arrays: each family stores them its fast way
(array.array for rclpy, numpy for rosbags).
"""
from __future__ import annotations

import array
import importlib
from typing import Any

import numpy as np

_NP_TO_TYPECODE = {np.dtype(np.float32): 'f', np.dtype(np.float64): 'd',
                   np.dtype(np.int8): 'b', np.dtype(np.uint8): 'B',
                   np.dtype(np.int16): 'h', np.dtype(np.uint16): 'H',
                   np.dtype(np.int32): 'i', np.dtype(np.uint32): 'I',
                   np.dtype(np.int64): 'q', np.dtype(np.uint64): 'Q'}

_BASE_NP = {'float32': np.float32, 'float64': np.float64, 'int8': np.int8, 'uint8': np.uint8,
            'int16': np.int16, 'uint16': np.uint16, 'int32': np.int32, 'uint32': np.uint32,
            'int64': np.int64, 'uint64': np.uint64, 'byte': np.uint8, 'char': np.uint8}


class RclpyFamily:
    name = 'rclpy'

    def cls(self, msgtype: str) -> Any:
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)

    def new(self, msgtype: str, **fields: Any) -> Any:
        out = {k: (self._seq(v) if isinstance(v, np.ndarray) else v) for k, v in fields.items()}
        return self.cls(msgtype)(**out)

    @staticmethod
    def _seq(a: np.ndarray) -> Any:
        a = np.ascontiguousarray(a)
        code = _NP_TO_TYPECODE.get(a.dtype)
        if code is None:
            return a.tolist()
        return array.array(code, a.tobytes())


class RosbagsFamily:
    name = 'rosbags'

    def cls(self, msgtype: str) -> Any:
        from prior_slam.io.bag import msg_class

        return msg_class(msgtype)

    def new(self, msgtype: str, **fields: Any) -> Any:
        from prior_slam.io.bag import typestore

        _, defs = typestore().fielddefs[msgtype]
        values: dict[str, Any] = {}
        for fname, (nodetype, desc) in defs:
            if fname in fields:
                values[fname] = self._coerce(fields[fname], nodetype, desc)
            else:
                values[fname] = self._default(nodetype, desc)
        return self.cls(msgtype)(**values)

    def _coerce(self, value: Any, nodetype: Any, desc: Any) -> Any:
        kind = int(nodetype)
        if kind in (3, 4) and int(desc[0][0]) == 1 and desc[0][1][0] in _BASE_NP:
            return np.asarray(value, dtype=_BASE_NP[desc[0][1][0]])
        return value

    def _default(self, nodetype: Any, desc: Any) -> Any:
        kind = int(nodetype)
        if kind == 1:  # base
            base = desc[0]
            if base == 'string':
                return ''
            if base == 'bool':
                return False
            return 0.0 if base.startswith('float') else 0
        if kind == 2:  # nested message
            return self.new(desc)
        sub_kind, sub_desc = desc[0]
        length = int(desc[1])
        if int(sub_kind) == 1 and sub_desc[0] in _BASE_NP:
            return np.zeros(length if kind == 3 else 0, dtype=_BASE_NP[sub_desc[0]])
        if kind == 3:
            return [self._default(sub_kind, sub_desc) for _ in range(length)]
        return []


RCLPY = RclpyFamily()
ROSBAGS = RosbagsFamily()


def family_of(msg: Any) -> RclpyFamily | RosbagsFamily:
    """The family a message instance belongs to."""
    return ROSBAGS if type(msg).__module__.startswith('rosbags') else RCLPY


def header(family: RclpyFamily | RosbagsFamily, stamp_ns: int, frame_id: str) -> Any:
    ns = int(stamp_ns)
    stamp = family.new('builtin_interfaces/msg/Time', sec=ns // 1_000_000_000,
                       nanosec=ns % 1_000_000_000)
    return family.new('std_msgs/msg/Header', stamp=stamp, frame_id=frame_id)

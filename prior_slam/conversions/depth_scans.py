"""Recorded depth images (Image / CompressedImage messages) to Scans, as a bag replays them.

The one conversion `prior-slam convert-depth`, `prior-slam slam` and `prior-slam register` use on
a bag's depth topic (depth_to_scan_node does the same live, with parameters instead):

- the pixels are read as recorded (uint16 units or float32 metres, no conversion), so a 32FC1
  +inf ("nothing within range") stays a no-return beam;
- the intrinsics come from the camera info; a camera's intrinsics do not change, so the first
  calibrated camera info of the bag serves the images recorded before it, and an uncalibrated
  one (K all zero) is left out;
- a strip that does not fit the image is the configuration's fault, not the image's: it raises
  ConfigError (the caller stops), while a malformed image raises DepthImageError (the caller
  drops that image and goes on).
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from prior_slam.conversions.image import (
    depth_raw_from_compressed_msg,
    depth_raw_from_image_msg,
    intrinsics_from_camera_info,
)
from prior_slam.conversions.time import stamp_to_ns
from prior_slam.core.depth import (
    DepthScanConfig,
    DepthToScan,
    Intrinsics,
    nominal_intrinsics,
    strip_row_for_height,
    strip_rows,
)
from prior_slam.core.scan import Scan
from prior_slam.errors import BagError, ConfigError, DepthImageError, PriorSlamError


CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'


def first_intrinsics(camera_infos: Iterable[Any]) -> tuple[Intrinsics | None, str | None]:
    """The intrinsics of the first calibrated camera info, and why the first refused one was
    refused (None when none was)."""
    refused = None
    for msg in camera_infos:
        try:
            return intrinsics_from_camera_info(msg), refused
        except PriorSlamError as err:
            refused = refused or str(err)
    return None, refused


def pick_info_topic(topics: dict[str, str], depth_topic: str, requested: str | None
                    ) -> str | None:
    """The CameraInfo topic for ``depth_topic``: ``requested`` (BagError if absent or of
    another type), else its sibling camera_info, else /camera/depth/camera_info, else the
    bag's only CameraInfo topic; None when there is none."""
    if requested is not None:
        if requested not in topics:
            known = sorted(t for t, ty in topics.items() if ty == CAMERA_INFO) or 'none'
            raise BagError(f'camera info topic {requested!r} is not in the bag (CameraInfo '
                           f'topics there: {known})')
        if topics[requested] != CAMERA_INFO:
            raise BagError(f'camera info topic {requested!r} holds {topics[requested]}, '
                           f'expected {CAMERA_INFO}')
        return requested
    base = depth_topic.removesuffix('/compressedDepth').removesuffix('/compressed')
    sibling = base.rsplit('/', 1)[0] + '/camera_info'
    for candidate in (sibling, '/camera/depth/camera_info'):
        if topics.get(candidate) == CAMERA_INFO:
            return candidate
    infos = [t for t, ty in topics.items() if ty == CAMERA_INFO]
    return infos[0] if len(infos) == 1 else None


class DepthScans:
    """One DepthToScan per camera model, built when first needed.

    ``camera_height`` (m, level mounting) picks the strip row that sees ``target_height`` at
    ``target_distance`` instead of ``config.row``; ``upside_down``: the camera is rolled 180 deg
    about its optical axis, so that row is counted from the other side of cy. Without camera info, images are converted with
    a centred pinhole of ``config.fallback_fov_deg`` if ``fallback`` is set, else refused.
    """

    def __init__(self, config: DepthScanConfig, intrinsics: Intrinsics | None = None,
                 camera_height: float | None = None, target_height: float = 1.0,
                 target_distance: float = 2.0, fallback: bool = True,
                 upside_down: bool = False) -> None:
        self.config = config.validate()
        self.intrinsics = intrinsics
        self._strip_for = None if camera_height is None else (
            float(camera_height), float(target_height), float(target_distance))
        self._upside_down = bool(upside_down)
        self._fallback = fallback
        self._cache: dict[Intrinsics, DepthToScan] = {}

    def camera_info(self, msg: Any) -> None:
        """Take a camera info's intrinsics for the images after it; DepthImageError if it is
        uncalibrated or malformed (the previous intrinsics stay)."""
        self.intrinsics = intrinsics_from_camera_info(msg)

    def converter(self, intrinsics: Intrinsics) -> DepthToScan:
        conv = self._cache.get(intrinsics)
        if conv is None:
            config = self.config
            if self._strip_for is not None:
                try:
                    row = strip_row_for_height(*self._strip_for, intrinsics,
                                               upside_down=self._upside_down)
                except DepthImageError as err:
                    # the geometry is the user's, not this image's: no image would fit it
                    msg = f'{err}: choose another camera or target height'
                    raise ConfigError(msg) from None
                config = DepthScanConfig(**{**config.__dict__, 'row': float(row)})
            try:
                strip_rows(config, intrinsics)
            except DepthImageError as err:
                msg = (f'{err}: the strip options (row {config.row!r}, scan height '
                       f'{config.height}) do not fit these {intrinsics.width} x '
                       f'{intrinsics.height} images')
                raise ConfigError(msg) from None
            conv = self._cache[intrinsics] = DepthToScan(config, intrinsics)
        return conv

    def convert(self, msg: Any, frame_id: str = '') -> Scan:
        """The scan of one depth Image or CompressedImage message, stamped with its header
        stamp; ``frame_id`` defaults to ``config.output_frame``."""
        if hasattr(msg, 'format'):
            depth = depth_raw_from_compressed_msg(msg)
        else:
            depth = depth_raw_from_image_msg(msg)
        cam = self.intrinsics
        if cam is None:
            if not self._fallback:
                raise DepthImageError('no calibrated camera info before this depth image')
            cam = nominal_intrinsics(depth.shape[1], depth.shape[0],
                                     self.config.fallback_fov_deg)
        return self.converter(cam).convert(depth, stamp_to_ns(msg.header.stamp), frame_id)

"""Fuzzed inputs into the core: every function returns a valid result or raises PriorSlamError.

No rclpy here. Anything else escaping (IndexError, MemoryError, numpy's ValueError, a
RuntimeWarning turned into an error by pytest) fails the test with the input that caused it.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prior_slam.core.depth import (
    REDUCERS,
    DepthScanConfig,
    DepthToScan,
    Intrinsics,
    decode_compressed_raw,
    depth_view,
    nominal_intrinsics,
    rvl_decode,
    strip_row_for_height,
)
from prior_slam.core.fastslam import FastSlam, FastSlamConfig
from prior_slam.core.grid import GridSpec, cast_rays
from prior_slam.core.metrics import f2_score
from prior_slam.core.resample import normalise_log_weights, systematic_resample
from prior_slam.core.scan import Scan
from prior_slam.errors import PriorSlamError
from strategies import ENCODINGS, FORMATS, HUGE_DIMS, SPECIAL_FLOATS, any_float, byte_data

FUZZ = settings(derandomize=True, max_examples=200, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
ints = st.one_of(st.sampled_from([-1, 0, 1, 2, 3, 2**31 - 1, 2**63 - 1, -2**63]),
                 st.integers(-5, 100))


def outcome(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """fn(...) or None when it raised the package's own error; anything else propagates."""
    try:
        return fn(*args, **kwargs)
    except PriorSlamError as err:
        assert str(err), 'a PriorSlamError must say what was wrong'
        return None


@FUZZ
@given(n=st.integers(0, 50), fill=st.sampled_from(SPECIAL_FLOATS), a_min=any_float,
       inc=any_float, r_min=any_float, r_max=any_float)
def test_scan_is_built_or_refused_with_a_scan_error(n: int, fill: float, a_min: float,
                                                    inc: float, r_min: float,
                                                    r_max: float) -> None:
    scan = outcome(Scan, np.full(n, fill, np.float32), a_min, inc, r_min, r_max)
    if scan is not None:
        assert len(scan.angles) == n > 0
        assert not (scan.valid_mask() & scan.no_return_mask()).any()


@FUZZ
@given(data=byte_data(2048), enc=st.sampled_from(ENCODINGS),
       w=st.one_of(st.sampled_from(HUGE_DIMS), st.integers(-3, 40)),
       h=st.one_of(st.sampled_from(HUGE_DIMS), st.integers(-3, 40)),
       step=st.one_of(st.sampled_from([0, -1, 2**40]), st.integers(0, 200)),
       big=st.booleans())
def test_depth_view_gives_the_claimed_shape_or_a_depth_image_error(
        data: np.ndarray, enc: str, w: int, h: int, step: int, big: bool) -> None:
    img = outcome(depth_view, data, enc, w, h, step, big)
    if img is not None:
        assert img.shape == (h, w)
        assert img.dtype in (np.uint16, np.float32)


@FUZZ
@given(fmt=st.one_of(st.sampled_from(FORMATS), st.text(max_size=30)), data=byte_data(1024))
def test_compressed_depth_decoding_gives_an_image_or_a_depth_image_error(
        fmt: str, data: np.ndarray) -> None:
    img = outcome(decode_compressed_raw, fmt, data)
    if img is not None:
        assert img.ndim == 2 and img.size > 0


@FUZZ
@given(data=byte_data(256))
def test_rvl_decoding_of_random_bytes_gives_an_image_or_a_depth_image_error(
        data: np.ndarray) -> None:
    img = outcome(rvl_decode, data.tobytes())
    if img is not None:
        assert img.ndim == 2


@FUZZ
@given(fx=any_float, cx=any_float, w=ints, h=ints, row=st.one_of(st.none(), any_float),
       height=ints, reducer=st.sampled_from([*REDUCERS, 'max', '']), min_valid=ints,
       range_min=any_float, range_max=any_float, scale=any_float,
       fill=st.sampled_from([*SPECIAL_FLOATS, 2.0]), dtype=st.sampled_from(['u2', 'f4', 'f8',
                                                                           'i4', 'u1']),
       shape_off=st.sampled_from([(0, 0), (0, 0), (1, 0), (0, -1)]))
def test_depth_to_scan_converts_or_raises_the_packages_error(
        fx: float, cx: float, w: int, h: int, row: float | None, height: int, reducer: str,
        min_valid: int, range_min: float, range_max: float, scale: float, fill: float,
        dtype: str, shape_off: tuple[int, int]) -> None:
    intr = outcome(Intrinsics, fx, fx, cx, cx, min(w, 2000), min(h, 2000))
    cfg = outcome(lambda: DepthScanConfig(row=row, height=height, reducer=reducer,
                                          min_valid=min_valid, range_min=range_min,
                                          range_max=range_max, depth_scale=scale).validate())
    if intr is None or cfg is None:
        return
    conv = outcome(DepthToScan, cfg, intr)
    if conv is None:
        return
    shape = (max(intr.height + shape_off[0], 0), max(intr.width + shape_off[1], 0))
    with np.errstate(all='ignore'):
        depth = np.full(shape, fill if dtype[0] == 'f' else 1500, dtype=dtype) \
            if dtype[0] == 'f' else np.full(shape, 1500, dtype=dtype)
    scan = outcome(conv.convert, depth, 1)
    if scan is not None:
        assert len(scan.ranges) == intr.width
        r = np.asarray(scan.ranges)
        assert not (np.isfinite(r) & ((r < cfg.range_min) | (r > cfg.range_max))).any()


@FUZZ
@given(w=ints, h=ints, fov=any_float, cam=any_float, wall=any_float, dist=any_float)
def test_nominal_intrinsics_and_strip_row_are_valid_or_refused(
        w: int, h: int, fov: float, cam: float, wall: float, dist: float) -> None:
    intr = outcome(nominal_intrinsics, w, h, fov)
    if intr is None:
        return
    assert intr.width == w and intr.height == h
    row = outcome(strip_row_for_height, cam, wall, dist, intr)
    if row is not None:
        assert math.isfinite(row)


@FUZZ
@given(res=any_float, w=ints, h=ints, ox=any_float, oy=any_float)
def test_grid_spec_is_valid_or_refused(res: float, w: int, h: int, ox: float,
                                       oy: float) -> None:
    spec = outcome(GridSpec, res, w, h, ox, oy)
    if spec is not None:
        assert spec.resolution > 0 and spec.width >= 1 and spec.height >= 1


@FUZZ
@given(values=st.fixed_dictionaries({}, optional={
    'particles': ints, 'beams': ints, 'resolution': any_float, 'alpha1': any_float,
    'map_mode': st.sampled_from(['shared', 'per_particle', 'bogus']),
    'proposal': st.sampled_from(['scanmatch', 'motion', '']),
    'max_laser_range': any_float, 'resample_threshold': any_float, 'seed': ints,
    'patch_size': ints, 'unknown_key': st.just(1)}))
def test_fastslam_config_is_valid_or_refused_with_a_config_error(values: dict) -> None:
    cfg = outcome(FastSlamConfig.from_mapping, values)
    if cfg is not None:
        assert cfg.particles >= 1


@FUZZ
@given(log_w=st.lists(any_float, max_size=20), seed=st.integers(0, 10))
def test_resampling_gives_indexes_in_range_or_refuses_the_weights(log_w: list[float],
                                                                  seed: int) -> None:
    with np.errstate(all='ignore'):
        w = outcome(normalise_log_weights, np.asarray(log_w, dtype=np.float64))
    if w is None:
        return
    idx = outcome(systematic_resample, w, np.random.default_rng(seed))
    if idx is not None:
        assert idx.shape == (len(log_w),)
        assert ((idx >= 0) & (idx < len(log_w))).all()


@FUZZ
@given(shape=st.tuples(st.integers(0, 5), st.integers(0, 5)),
       other=st.tuples(st.integers(0, 5), st.integers(0, 5)), thr=any_float)
def test_f2_score_is_in_range_or_refused(shape: tuple[int, int], other: tuple[int, int],
                                         thr: float) -> None:
    p = np.full(shape, 0.7)
    truth = np.ones(other, bool)
    with np.errstate(all='ignore'):
        score = outcome(f2_score, p, truth, thr)
    if score is not None:
        f2 = score.as_dict().get('f2', next(iter(score.as_dict().values())))
        assert math.isnan(f2) or 0.0 <= f2 <= 1.0


@FUZZ
@given(x=any_float, y=any_float, angles=st.lists(any_float, max_size=8),
       rng=st.one_of(any_float, st.floats(0.0, 50.0)))
def test_ray_casting_returns_one_range_per_angle_or_refuses(x: float, y: float,
                                                            angles: list[float],
                                                            rng: float) -> None:
    spec = GridSpec(0.1, 30, 20, -1.0, -1.0)
    occ = np.zeros(spec.shape, bool)
    occ[0, :] = True
    with np.errstate(all='ignore'):
        r = outcome(cast_rays, occ, spec, x, y, np.asarray(angles, float), max_range=rng)
    if r is not None:
        assert np.asarray(r).shape == (len(angles),)


def _box_scan(stamp: int, n: int = 90) -> Scan:
    angles = -math.pi + 2 * math.pi / n * np.arange(n)
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide='ignore'):
        ranges = np.minimum(np.where(c != 0, 2.0 / np.abs(c), np.inf),
                            np.where(s != 0, 1.5 / np.abs(s), np.inf))
    return Scan(ranges.astype(np.float32), -math.pi, 2 * math.pi / n, 0.05, 8.0, stamp, 'l')


hostile_scans = st.builds(
    lambda n, fill, r_max, r_min: outcome(Scan, np.full(n, fill, np.float32), -math.pi,
                                          2 * math.pi / max(n, 1), r_min, r_max),
    st.integers(1, 400), st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 0.02, 2.5,
                                          1e5, 1e30]),
    st.sampled_from([8.0, 30.0, 1e3, 1e6, 1e30]), st.sampled_from([0.0, 0.05, 5.0]))
hostile_poses = st.tuples(st.sampled_from([0.0, 0.3, -0.2, 5.0, 1e4, 1e7, 1e30, -1e30,
                                           math.nan, math.inf]),
                          st.sampled_from([0.0, 0.1, 1e7, math.nan]),
                          st.sampled_from([0.0, 0.5, -3.0, 1e9, math.nan, math.inf]))


@pytest.mark.parametrize('map_mode', ['shared', 'per_particle'])
def test_fastslam_processes_hostile_scans_and_poses_or_refuses_them(map_mode: str) -> None:
    """Scans with huge range_max or NaN ranges, poses far away or NaN: processed or refused,
    the filter stays usable and its map stays bounded."""
    slam = FastSlam(FastSlamConfig(particles=3, map_mode=map_mode, beams=20,
                                   scanmatch_beams=40, minimum_travel_distance=0.0,
                                   minimum_travel_heading=0.0),
                    rng=np.random.default_rng(1), initial_pose=(0.0, 0.0, 0.0))
    assert slam.process((0.0, 0.0, 0.0), _box_scan(1))
    state = {'t': 1, 'x': 0.0}

    @settings(derandomize=True, max_examples=80, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(scan=hostile_scans, odom=hostile_poses, reset=st.one_of(st.none(), hostile_poses))
    def feed(scan: Scan | None, odom: tuple, reset: tuple | None) -> None:
        state['t'] += 1
        with np.errstate(all='ignore'):
            if reset is not None:
                outcome(slam.reset_pose, *reset)
            if scan is not None:
                scan = Scan(scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min,
                            scan.range_max, state['t'], 'l')
                outcome(slam.process, odom, scan)
        pose = np.asarray(slam.pose, dtype=float)
        assert pose.shape == (3,)
        assert slam.map.logodds.size <= 100_000_000

    feed()
    # still a working filter: a good scan near the origin is accepted after a reset
    slam.reset_pose(0.0, 0.0, 0.0)
    state['x'] = float(np.asarray(slam._last_odom)[0]) if slam._last_odom is not None else 0.0
    odom = tuple(float(v) for v in slam._last_odom) if slam._last_odom is not None else (
        0.0, 0.0, 0.0)
    slam.process(odom, _box_scan(state['t'] + 1))
    assert np.isfinite(np.asarray(slam.pose, dtype=float)).all()

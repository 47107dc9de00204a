"""Depth image -> scan core: geometry, reducers, REP 117, encodings, bad input."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from prior_slam.core.depth import (
    REDUCERS,
    DepthScanConfig,
    DepthToScan,
    Intrinsics,
    decode_compressed_depth,
    decode_compressed_raw,
    decode_depth,
    encode_compressed_depth,
    encode_png16,
    nominal_intrinsics,
    reference_depth_to_scan,
    reference_rvl_decode,
    rvl_decode,
    rvl_encode,
    strip_row_for_height,
    strip_rows,
    to_metres,
)
from prior_slam.errors import ConfigError, DepthImageError

KINECT = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
TUM_FR3 = Intrinsics(fx=535.4, fy=539.2, cx=320.1, cy=247.6, width=640, height=480)


def wall_depth(intr: Intrinsics, distance: float, alpha: float) -> np.ndarray:
    """Optical-axis depth of a vertical wall whose normal is rotated by alpha about the camera y.

    In the scan frame the wall's normal points at bearing -alpha, so r(phi) = D / cos(phi + alpha).
    """
    u = np.arange(intr.width, dtype=np.float64)
    x = (u - intr.cx) / intr.fx
    z = distance / (math.sin(alpha) * x + math.cos(alpha))
    return np.tile(z, (intr.height, 1))


@pytest.mark.parametrize('reducer', REDUCERS)
def test_planar_wall_gives_exact_ranges_for_every_reducer(reducer: str) -> None:
    distance, alpha = 1.7, math.radians(20.0)
    depth = wall_depth(KINECT, distance, alpha).astype(np.float32)
    rng = np.random.default_rng(7)
    holes = rng.random(depth.shape) < 0.3          # invalid pixels of every 32FC1 kind
    depth[holes] = rng.choice(np.array([np.nan, 0.0, -np.inf, -1.0], dtype=np.float32),
                              size=int(holes.sum()))
    depth[:, 100] = np.nan                          # one column without any data
    cfg = DepthScanConfig(reducer=reducer, range_min=0.1, range_max=10.0)
    conv = DepthToScan(cfg, KINECT)
    u = np.arange(KINECT.width)
    phi = -np.arctan((u - KINECT.cx) / KINECT.fx)
    expected_cols = distance / np.cos(phi + alpha)
    cols = conv.column_ranges(depth)
    assert np.isnan(cols[100])
    keep = u != 100
    np.testing.assert_allclose(cols[keep], expected_cols[keep], rtol=2e-6)

    scan = conv.convert(depth)
    assert scan.ranges.shape == (640,)
    assert scan.angle_min == pytest.approx(phi[-1])
    assert scan.angle_max == pytest.approx(phi[0])
    # every beam is within half an increment of the wall's range at the beam's own angle
    finite = np.isfinite(scan.ranges)
    assert finite.sum() >= 638
    at_beam = distance / np.cos(scan.angles + alpha)
    slope = np.abs(np.tan(scan.angles + alpha)) * at_beam
    assert np.all(np.abs(scan.ranges[finite] - at_beam[finite])
                  <= slope[finite] * scan.angle_increment * 0.6 + 1e-5)


def test_sixteen_bit_wall_ranges_are_exact_to_the_millimetre() -> None:
    depth_m = wall_depth(KINECT, 2.0, math.radians(-10.0))
    mm = np.rint(depth_m * 1000.0).astype(np.uint16)
    cols = DepthToScan(DepthScanConfig(range_max=10.0), KINECT).column_ranges(mm)
    u = np.arange(640)
    k = np.sqrt(1.0 + ((u - KINECT.cx) / KINECT.fx) ** 2)
    np.testing.assert_allclose(cols, mm[0] * 1e-3 * k, rtol=1e-6)


def test_scan_angles_increase_counter_clockwise_from_the_right_edge() -> None:
    depth = np.full((480, 640), 2.5, dtype=np.float32)
    depth[:, :40] = 1.0  # an obstacle at the image's left = the robot's left = positive angles
    scan = DepthToScan(DepthScanConfig(), KINECT).convert(depth)
    near = np.flatnonzero(scan.ranges < 1.5)
    assert near.min() > 590 and scan.angles[near].min() > 0.4
    assert scan.angle_increment > 0


def test_reducers_differ_as_documented_on_a_mixed_column() -> None:
    intr = Intrinsics(100.0, 100.0, 0.0, 2.0, 2, 5)  # column 0 on the optical axis
    col = np.repeat(np.array([[1.0], [1.2], [2.0], [np.nan], [1.3]], dtype=np.float32), 2, 1)
    got = {}
    for reducer in REDUCERS:
        cfg = DepthScanConfig(height=5, reducer=reducer, range_min=0.1)
        got[reducer] = float(DepthToScan(cfg, intr).column_ranges(col)[0])
    assert got['mean'] == pytest.approx((1.0 + 1.2 + 2.0 + 1.3) / 4)
    assert got['median'] == pytest.approx((1.2 + 1.3) / 2)
    assert got['min'] == pytest.approx(1.0)


@pytest.mark.parametrize('dtype', [np.uint16, np.float32])
def test_min_reducer_passes_over_out_of_range_pixels_as_depthimage_to_laserscan(dtype) -> None:
    # A few 0.30 m speckle pixels (below range_min) in a strip that sees a wall 2 m away:
    # depthimage_to_laserscan keeps the closest in-range pixel, so every beam sees the wall.
    mm = np.full((480, 640), 2000, np.uint16)
    mm[235, 100:110] = 300
    mm[238, 300:305] = 3500                      # beyond range_max: passed over too
    depth = mm if dtype == np.uint16 else mm.astype(np.float32) / 1000.0
    cfg = DepthScanConfig(reducer='min')
    scan = DepthToScan(cfg, KINECT).convert(depth)
    assert np.isfinite(scan.ranges).all()
    assert 2.0 <= scan.ranges.min() and scan.ranges.max() < 2.4     # 2 m along the axis
    ref = reference_depth_to_scan(depth, cfg, KINECT)
    np.testing.assert_allclose(scan.ranges, ref.ranges, rtol=1e-5)
    # a column with no in-range pixel keeps REP 117: too close -inf, too far +inf, and a
    # column with both is too close
    intr = Intrinsics(100.0, 100.0, 1.0, 2.0, 3, 5)
    strip = np.array([[0.2, 5.0, 0.2], [0.3, 4.0, 5.0], [np.nan, np.nan, 4.0],
                      [0.2, 5.0, np.nan], [0.3, 6.0, 0.3]], dtype=np.float32)
    cfg = DepthScanConfig(height=5, reducer='min', range_min=0.4, range_max=3.0)
    conv = DepthToScan(cfg, intr)
    r = conv.column_ranges(strip)
    assert r[0] == -np.inf and r[1] == np.inf and r[2] == -np.inf
    np.testing.assert_array_equal(conv.convert(strip).ranges,
                                  reference_depth_to_scan(strip, cfg, intr).ranges)


def test_ranges_follow_rep_117_outside_limits_and_without_data() -> None:
    intr = Intrinsics(100.0, 100.0, 2.0, 2.0, 5, 5)
    depth = np.ones((5, 5), dtype=np.float32)
    depth[:, 0] = 5.0            # beyond range_max -> +inf
    depth[:, 1] = 0.2            # below range_min -> -inf
    depth[:, 2] = np.nan         # no data -> NaN
    depth[:, 3] = np.inf         # 32FC1 "too far" pixels -> +inf (nothing within range)
    depth[:4, 4] = np.nan        # one valid pixel, fewer than min_valid -> NaN
    cfg = DepthScanConfig(height=5, min_valid=2, range_min=0.4, range_max=3.0)
    r = DepthToScan(cfg, intr).column_ranges(depth)
    assert r[0] == np.inf and r[1] == -np.inf and np.isnan(r[2]) and r[3] == np.inf
    assert np.isnan(r[4])
    cfg1 = DepthScanConfig(height=5, min_valid=1)
    assert np.isfinite(DepthToScan(cfg1, intr).column_ranges(depth)[4])


def test_closest_reading_wins_when_columns_share_a_beam() -> None:
    conv = DepthToScan(DepthScanConfig(range_max=10.0), KINECT)
    counts = np.diff(np.r_[conv._starts, conv._cols.size])  # columns per beam
    shared = int(np.flatnonzero(counts > 1)[0])
    members = conv._cols[conv._starts[shared]:conv._starts[shared] + counts[shared]]
    depth = np.full((480, 640), 3.0, dtype=np.float32)
    depth[:, members[0]] = 1.0
    depth[:, members[1]] = np.nan
    r = conv.convert(depth).ranges[shared]
    k = math.sqrt(1 + ((members[0] - KINECT.cx) / KINECT.fx) ** 2)
    assert r == pytest.approx(1.0 * k, rel=1e-6)


def test_every_beam_gets_a_column_so_a_full_wall_has_no_gaps() -> None:
    depth = np.full((480, 640), 2.0, dtype=np.float32)
    for intr in (KINECT, TUM_FR3, nominal_intrinsics(320, 240)):
        d = depth[:intr.height, :intr.width]
        assert np.isfinite(DepthToScan(DepthScanConfig(), intr).convert(d).ranges).all()


@pytest.mark.parametrize('reducer', REDUCERS)
@pytest.mark.parametrize('dtype', ['uint16', 'float32'])
def test_vectorised_core_equals_the_reference_loop_on_random_images(reducer: str,
                                                                    dtype: str) -> None:
    rng = np.random.default_rng(11)
    for trial in range(4):
        w, h = int(rng.integers(8, 90)), int(rng.integers(24, 60))
        intr = Intrinsics(fx=float(rng.uniform(20, 120)), fy=float(rng.uniform(20, 120)),
                          cx=float(rng.uniform(0, w - 1)), cy=float(rng.uniform(10, h - 11)),
                          width=w, height=h)
        mm = rng.integers(100, 6000, size=(h, w)).astype(np.uint16)
        mm[rng.random((h, w)) < 0.35] = 0
        mm[:, int(rng.integers(0, w))] = 0
        if dtype == 'uint16':
            depth = mm
        else:
            depth = to_metres(mm)
            depth[rng.random((h, w)) < 0.05] = np.inf
        cfg = DepthScanConfig(row=None if trial % 2 else float(rng.integers(10, h - 10)),
                              height=int(rng.integers(1, 20)), reducer=reducer,
                              min_valid=int(rng.integers(1, 3)), range_min=0.5, range_max=4.0)
        if cfg.min_valid > cfg.height:
            cfg = DepthScanConfig(**{**cfg.__dict__, 'min_valid': 1})
        fast = DepthToScan(cfg, intr).convert(depth, stamp_ns=5, frame_id='f')
        ref = reference_depth_to_scan(depth, cfg, intr, stamp_ns=5, frame_id='f')
        np.testing.assert_allclose(fast.ranges, ref.ranges, rtol=1e-5)
        assert fast.angle_min == pytest.approx(ref.angle_min)
        assert fast.angle_increment == pytest.approx(ref.angle_increment)
        assert (fast.stamp_ns, fast.frame_id) == (5, 'f')


def test_full_size_kinect_frame_equals_the_reference_loop() -> None:
    rng = np.random.default_rng(5)
    mm = rng.integers(300, 4000, size=(480, 640)).astype(np.uint16)
    mm[rng.random(mm.shape) < 0.2] = 0
    cfg = DepthScanConfig(row=300.0)
    np.testing.assert_allclose(DepthToScan(cfg, KINECT).convert(mm).ranges,
                               reference_depth_to_scan(mm, cfg, KINECT).ranges, rtol=1e-5)


@pytest.mark.parametrize('reducer', REDUCERS)
def test_real_tum_frame_converts_and_matches_the_reference(datasets, reducer: str) -> None:
    import cv2

    from conftest import dataset_file

    path = dataset_file(datasets, 'tum_rgbd_single_frame_open3d/TUM_depth.png')
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (480, 640)
    cfg = DepthScanConfig(reducer=reducer, depth_scale=1.0 / 5000.0, range_max=10.0)
    scan = DepthToScan(cfg, TUM_FR3).convert(raw)
    ref = reference_depth_to_scan(raw, cfg, TUM_FR3)
    np.testing.assert_allclose(scan.ranges, ref.ranges, rtol=1e-5)
    finite = np.isfinite(scan.ranges)
    assert finite.sum() > 320
    assert np.nanmin(scan.ranges[finite]) >= 1.4  # the frame's depths are 1.46 .. 9.33 m
    # the file bytes decoded as a 16-bit PNG CompressedImage give the same pixels
    from_png = decode_compressed_raw('16UC1; png', path.read_bytes())
    assert np.array_equal(from_png, raw)


def test_strip_row_for_height_follows_the_pinhole_model() -> None:
    row = strip_row_for_height(0.3, 1.0, 2.0, KINECT)
    assert row == round(239.5 + 525.0 * (0.3 - 1.0) / 2.0)
    assert strip_row_for_height(0.5, 0.5, 3.0, KINECT) == 240
    with pytest.raises(DepthImageError, match='outside the image'):
        strip_row_for_height(0.3, 3.0, 0.5, KINECT)
    with pytest.raises(ConfigError, match="'target_distance'"):
        strip_row_for_height(0.3, 1.0, 0.0, KINECT)


def test_strip_row_for_height_of_an_upside_down_camera_is_mirrored_about_cy() -> None:
    # rolled 180 deg about the optical axis, the image's rows are reversed: the wall band a
    # low camera sees above cy is below it
    up = strip_row_for_height(0.3, 1.0, 2.0, KINECT)
    down = strip_row_for_height(0.3, 1.0, 2.0, KINECT, upside_down=True)
    assert down == round(239.5 - 525.0 * (0.3 - 1.0) / 2.0) and down > 239.5 > up


def test_strip_is_centred_on_the_row() -> None:
    assert strip_rows(DepthScanConfig(), KINECT) == (230, 250)
    assert strip_rows(DepthScanConfig(row=100.0, height=1), KINECT) == (100, 101)
    assert strip_rows(DepthScanConfig(row=10.0, height=20), KINECT) == (0, 20)


def test_nominal_intrinsics_span_the_field_of_view() -> None:
    intr = nominal_intrinsics(640, 480, 58.0)
    assert math.degrees(intr.horizontal_fov) == pytest.approx(58.0)
    assert (intr.cx, intr.cy) == (319.5, 239.5)


# -- encodings ---------------------------------------------------------------------------------

def _random_mm(shape: tuple[int, int], seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mm = rng.integers(400, 9000, size=shape).astype(np.uint16)
    mm[rng.random(shape) < 0.25] = 0
    return mm


@pytest.mark.parametrize('bigendian', [False, True])
@pytest.mark.parametrize('pad', [0, 3, 8])
def test_raw_encodings_round_trip_with_step_padding_and_byte_order(bigendian: bool,
                                                                    pad: int) -> None:
    mm = _random_mm((7, 11))
    metres = to_metres(mm)
    order = '>' if bigendian else '<'
    for encoding, pixels in (('16UC1', mm.astype(f'{order}u2')),
                             ('mono16', mm.astype(f'{order}u2')),
                             ('32FC1', metres.astype(f'{order}f4'))):
        rows = pixels.view(np.uint8).reshape(7, -1)
        step = rows.shape[1] + pad
        data = np.zeros((7, step), dtype=np.uint8)
        data[:, :rows.shape[1]] = rows
        data[:, rows.shape[1]:] = 0xAB  # padding garbage must be ignored
        got = decode_depth(data.tobytes(), encoding, 11, 7, step, bigendian)
        assert got.dtype == np.float32
        np.testing.assert_array_equal(np.isnan(got), mm == 0)
        np.testing.assert_allclose(got[mm > 0], metres[mm > 0], rtol=1e-7)


@pytest.mark.parametrize('codec', ['png', 'rvl'])
def test_compressed_depth_round_trips_16_bit_exactly(codec: str) -> None:
    mm = _random_mm((48, 64))
    mm[0, 0] = 9999  # just inside the publisher's depth_max of 10 m
    fmt, data = encode_compressed_depth(mm, '16UC1', codec)
    assert fmt == f'16UC1; compressedDepth {codec}'
    assert struct.unpack('<i', data[:4])[0] == 0  # INV_DEPTH, as image_transport writes it
    assert np.array_equal(decode_compressed_raw(fmt, data), mm)
    got = decode_compressed_depth(fmt, data)
    np.testing.assert_array_equal(np.isnan(got), mm == 0)


@pytest.mark.parametrize('codec', ['png', 'rvl'])
def test_compressed_depth_32fc1_round_trips_within_inverse_depth_quantisation(codec: str) -> None:
    rng = np.random.default_rng(4)
    z = rng.uniform(0.3, 9.5, size=(30, 40)).astype(np.float32)
    z[rng.random(z.shape) < 0.2] = np.nan
    z[0, :3] = (0.0, 12.0, np.inf)  # invalid, beyond depth_max 10, too far: all invalid
    fmt, data = encode_compressed_depth(z, '32FC1', codec)
    a, b = struct.unpack('<ff', data[4:12])
    assert a == pytest.approx(100 * 101) and b == pytest.approx(1 - 100 * 101 / 10.0)
    got = decode_compressed_depth(fmt, data)
    valid = np.isfinite(z) & (z > 0) & (z < 10)
    np.testing.assert_array_equal(np.isnan(got), ~valid)
    # one inverse-depth step is z^2 / A
    assert np.all(np.abs(got[valid] - z[valid]) <= z[valid] ** 2 / a * 1.01 + 1e-6)


def test_plain_sixteen_bit_png_round_trips() -> None:
    mm = _random_mm((20, 30))
    fmt, data = encode_png16(mm)
    assert np.array_equal(decode_compressed_raw(fmt, data), mm)
    assert np.array_equal(decode_compressed_raw('png', data), mm)


def test_rvl_matches_the_reference_bitstream() -> None:
    # zeros=2, nonzeros=2, zigzag deltas 10 and 0 -> nibbles 2 2 A 1 0, one big word
    data = rvl_encode(np.array([[0, 0, 5, 5]], dtype=np.uint16))
    assert data == struct.pack('<IIi', 4, 1, 0x22A10000)
    assert rvl_decode(data).tolist() == [[0, 0, 5, 5]]
    big = _random_mm((33, 17), seed=9)
    big[5:9] = 0
    assert np.array_equal(rvl_decode(rvl_encode(big)), big)


def _rvl_frames() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(12)
    noisy = (rng.uniform(800, 4000, size=(1, 640))
             + rng.normal(0, 10, size=(480, 640))).astype(np.uint16)
    noisy[rng.random(noisy.shape) < 0.2] = 0
    every_other = np.zeros((480, 640), np.uint16)
    every_other.reshape(-1)[1::2] = rng.integers(1, 65536, size=every_other.size // 2)
    sparse = np.zeros((61, 77), np.uint16)
    sparse.reshape(-1)[rng.choice(sparse.size, 40, replace=False)] = rng.integers(1, 65536, 40)
    corner = np.zeros((480, 640), np.uint16)
    corner[-1, -1] = 7
    return {
        'all invalid': np.zeros((480, 640), np.uint16),
        'all valid': rng.integers(1, 65536, size=(48, 64)).astype(np.uint16),
        'all 65535': np.full((33, 17), 65535, np.uint16),
        '0 and 65535 alternating': np.tile(np.array([0, 65535, 65535, 0, 1], np.uint16), (9, 5)),
        'sparse': sparse,
        'one valid pixel': np.array([[4321]], np.uint16),
        'one invalid pixel': np.array([[0]], np.uint16),
        'last pixel of a frame': corner,
        'odd sizes': _random_mm((7, 13)),
        'one row': _random_mm((1, 641)),
        'one column': _random_mm((641, 1)),
        'noisy Kinect frame': noisy,
        'every other pixel': every_other,
        'random': rng.integers(0, 65536, size=(127, 93)).astype(np.uint16),
    }


@pytest.mark.parametrize('name', list(_rvl_frames()))
def test_rvl_decode_gives_the_image_and_the_reference_loops_output(name: str) -> None:
    img = _rvl_frames()[name]
    data = rvl_encode(img)
    got = rvl_decode(data)
    assert got.dtype == np.uint16 and got.shape == img.shape
    np.testing.assert_array_equal(got, img)
    np.testing.assert_array_equal(got, reference_rvl_decode(data))
    np.testing.assert_array_equal(rvl_decode(np.frombuffer(data, np.uint8)), img)


def test_rvl_decode_of_the_real_tum_frame_is_exact(datasets) -> None:
    import cv2

    from conftest import dataset_file

    path = dataset_file(datasets, 'tum_rgbd_single_frame_open3d/TUM_depth.png')
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    data = rvl_encode(img)
    np.testing.assert_array_equal(rvl_decode(data), img)
    np.testing.assert_array_equal(rvl_decode(data), reference_rvl_decode(data))


def _outcome(fn, data: bytes) -> np.ndarray | str:
    try:
        return fn(data)
    except DepthImageError as err:
        return str(err)


@pytest.mark.parametrize('shape', [(9, 11), (120, 160)])  # a few runs; thousands of runs
def test_rvl_decode_fails_as_the_reference_loop_on_truncated_or_corrupt_data(shape) -> None:
    rng = np.random.default_rng(5)
    messages = set()
    for trial in range(60):
        data = bytearray(rvl_encode(_random_mm(shape, seed=trial)))
        if trial % 3 == 0:
            data = data[:int(rng.integers(0, len(data)))]
        elif trial % 3 == 1:
            for at in rng.integers(8, len(data), size=3):
                data[at] = int(rng.integers(0, 256))
        else:
            data[8:] = rng.integers(0, 256, size=len(data) - 8, dtype=np.uint8).tobytes()
        got = _outcome(rvl_decode, bytes(data))
        want = _outcome(reference_rvl_decode, bytes(data))
        if isinstance(want, str):
            assert got == want
            messages.add(want.split(' at ')[0].split(' after ')[0])
        else:
            np.testing.assert_array_equal(got, want)
    assert len(messages) >= 2  # both "ends after" and "malformed at" were met


def _rvl_nibbles(cols: int, rows: int, nibbles: list[int]) -> bytes:
    nibbles = nibbles + [0] * (-len(nibbles) % 8)
    words = [sum(n << (28 - 4 * i) for i, n in enumerate(nibbles[j:j + 8]))
             for j in range(0, len(nibbles), 8)]
    return struct.pack(f'<II{len(words)}I', cols, rows, *words)


@pytest.mark.parametrize('length', [1, 2, 8, 9, 10, 11, 15, 21])
def test_rvl_decode_reads_overlong_varints_as_the_reference_loop(length: int) -> None:
    # a count or delta padded with continued zero digits: no encoder writes it, but it is valid
    def varint(value: int) -> list[int]:
        digits = [(value >> (3 * i)) & 7 for i in range(length)]
        return [d | 8 for d in digits[:-1]] + [digits[-1]]
    # 1 zero, 2 nonzero: zigzag 6 (+3) and 1 (-1)
    data = _rvl_nibbles(3, 1, varint(1) + varint(2) + varint(6) + varint(1))
    assert rvl_decode(data).tolist() == [[0, 3, 2]]
    np.testing.assert_array_equal(rvl_decode(data), reference_rvl_decode(data))


def test_rvl_decode_refuses_a_count_past_63_bits() -> None:
    # 22 nibbles: no encoder writes it, and summed in 64 bits it is negative
    data = _rvl_nibbles(1, 1, [0xF] * 21 + [0x7, 0x1, 0x2])
    with pytest.raises(DepthImageError, match='malformed at pixel'):
        rvl_decode(data)
    data = _rvl_nibbles(1, 1, [0x0] + [0xF] * 21 + [0x7, 0x2])
    with pytest.raises(DepthImageError, match='malformed at pixel 0 of 1'):
        rvl_decode(data)


# -- bad input ---------------------------------------------------------------------------------

def test_unknown_encoding_raises_naming_it() -> None:
    with pytest.raises(DepthImageError, match="'rgb8'"):
        decode_depth(bytes(12), 'rgb8', 2, 2, 6)


def test_size_not_matching_step_raises() -> None:
    with pytest.raises(DepthImageError, match='step'):
        decode_depth(bytes(10), '16UC1', 3, 2, 6)
    with pytest.raises(DepthImageError, match='step 4 is smaller'):
        decode_depth(bytes(8), '16UC1', 3, 2, 4)


def test_empty_image_raises() -> None:
    with pytest.raises(DepthImageError, match='empty'):
        decode_depth(b'', '16UC1', 0, 0, 0)
    with pytest.raises(DepthImageError, match='non-empty'):
        DepthToScan(DepthScanConfig(), KINECT).convert(np.zeros((0, 640), np.float32))


def test_strip_outside_the_image_raises() -> None:
    with pytest.raises(DepthImageError, match=r'strip rows \[470, 490\)'):
        DepthToScan(DepthScanConfig(row=480.0), KINECT)
    with pytest.raises(DepthImageError, match='outside'):
        DepthToScan(DepthScanConfig(height=481), KINECT)


def test_image_not_matching_the_camera_raises() -> None:
    with pytest.raises(DepthImageError, match='does not match the camera info 640 x 480'):
        DepthToScan(DepthScanConfig(), KINECT).convert(np.ones((240, 320), np.float32))


@pytest.mark.parametrize(('field', 'kwargs'), [
    ('reducer', {'reducer': 'average'}),
    ('height', {'height': 0}),
    ('min_valid', {'min_valid': 21}),
    ('range_min < range_max', {'range_min': 3.0, 'range_max': 3.0}),
    ('range_max', {'range_max': float('nan')}),
    ('fallback_fov_deg', {'fallback_fov_deg': 180.0}),
    ('depth_scale', {'depth_scale': 0.0}),
])
def test_config_validate_raises_naming_the_field(field: str, kwargs: dict) -> None:
    with pytest.raises(ConfigError, match=field):
        DepthScanConfig(**kwargs).validate()


def test_bad_intrinsics_raise_naming_the_field() -> None:
    with pytest.raises(DepthImageError, match="'fx'"):
        Intrinsics(0.0, 1.0, 1.0, 1.0, 4, 4)
    with pytest.raises(DepthImageError, match="'width'"):
        Intrinsics(1.0, 1.0, 1.0, 1.0, 0, 4)


def test_bad_compressed_data_raises() -> None:
    with pytest.raises(DepthImageError, match="'bgr8; jpeg compressed bgr8'"):
        decode_compressed_raw('bgr8; jpeg compressed bgr8', b'x' * 20)
    with pytest.raises(DepthImageError, match='header'):
        decode_compressed_raw('16UC1; compressedDepth png', b'\0' * 12)
    with pytest.raises(DepthImageError, match='not a readable PNG'):
        decode_compressed_raw('16UC1; compressedDepth png', b'\0' * 40)
    fmt, data = encode_compressed_depth(_random_mm((10, 10)), '16UC1', 'rvl')
    with pytest.raises(DepthImageError, match='RVL'):
        decode_compressed_raw(fmt, data[:30])
    with pytest.raises(DepthImageError, match='8-bit|16-bit'):
        import cv2
        decode_compressed_raw('16UC1; png', cv2.imencode('.png', np.zeros((4, 4), np.uint8))[1])


@pytest.mark.parametrize('valid_rows', [480, 60, 0])
def test_rvl_decodes_frames_of_mostly_invalid_pixels(valid_rows) -> None:
    # open space or a covered lens: RVL codes the long runs of 0 in a few nibbles, so the data
    # is far smaller than the image (24 bytes for an all-invalid 640 x 480 frame)
    img = np.zeros((480, 640), dtype=np.uint16)
    img[210:210 + valid_rows, :] = 2000
    data = rvl_encode(img)
    assert np.array_equal(rvl_decode(data), img)


def test_a_compressed_image_claiming_a_huge_size_is_refused_before_decoding() -> None:
    import struct

    import cv2

    ok, png = cv2.imencode('.png', np.zeros((4, 4), dtype=np.uint16))
    assert ok
    png = bytearray(png.tobytes())
    png[16:24] = struct.pack('>II', 12000, 12000)           # IHDR width and height
    with pytest.raises(DepthImageError, match='claims 12000 x 12000 pixels'):
        decode_compressed_raw('16UC1; png', bytes(png))
    with pytest.raises(DepthImageError, match='claims 12000 x 12000 pixels'):
        rvl_decode(struct.pack('<II', 12000, 12000) + bytes(16))


def test_camera_info_intrinsics_come_from_p_when_usable_else_k() -> None:
    # image_geometry (so depthimage_to_laserscan) projects with P, which a rectifying driver
    # sets apart from K; an unset (zero) or non-finite P leaves K in use
    from prior_slam.conversions.family import ROSBAGS
    from prior_slam.conversions.image import camera_info_msg, intrinsics_from_camera_info

    msg = camera_info_msg(KINECT, 0, 'optical', ROSBAGS)
    msg.p = np.array([570.0, 0.0, 314.0, 0.0, 0.0, 571.0, 242.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    got = intrinsics_from_camera_info(msg)
    assert (got.fx, got.fy, got.cx, got.cy) == (570.0, 571.0, 314.0, 242.0)
    msg.binning_x = msg.binning_y = 2                      # ROI and binning apply to P too
    got = intrinsics_from_camera_info(msg)
    assert (got.fx, got.cx, got.width) == (285.0, 157.0, 320)
    msg.binning_x = msg.binning_y = 0
    for bad in (np.zeros(12), np.r_[np.nan, np.zeros(11)],
                np.array([570.0, 0, 314, 0, 0, 0.0, 242, 0, 0, 0, 1, 0])):
        msg.p = bad
        got = intrinsics_from_camera_info(msg)
        assert (got.fx, got.fy, got.cx, got.cy) == (525.0, 525.0, 319.5, 239.5)
    msg.k = np.zeros(9)                                     # uncalibrated: refused
    with pytest.raises(DepthImageError, match='uncalibrated'):
        intrinsics_from_camera_info(msg)

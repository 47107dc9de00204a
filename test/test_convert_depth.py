"""`prior-slam convert-depth`: a copy of a bag with a LaserScan topic from its depth topic."""
from __future__ import annotations

import numpy as np
import pytest

from prior_slam.cli import main
from prior_slam.conversions.family import ROSBAGS
from prior_slam.conversions.image import camera_info_msg, compressed_depth_msg, depth_image_msg
from prior_slam.conversions.scan import scan_from_msg
from prior_slam.core.depth import DepthScanConfig, DepthToScan, Intrinsics
from prior_slam.io.bag import BagReader, BagWriter, msg_class

INTR = Intrinsics(fx=60.0, fy=60.0, cx=39.5, cy=29.5, width=80, height=60)
T0 = 1_000_000_000


def _frames(n: int = 3) -> list[np.ndarray]:
    rng = np.random.default_rng(2)
    out = []
    for _ in range(n):
        mm = rng.integers(500, 2900, size=(INTR.height, INTR.width)).astype(np.uint16)
        mm[rng.random(mm.shape) < 0.2] = 0
        out.append(mm)
    return out


def _write_bag(path, frames, compressed: bool = False, info: bool = True,
               storage: str = 'sqlite3') -> None:
    topic = '/camera/depth/image_raw' + ('/compressedDepth' if compressed else '')
    with BagWriter(path, storage=storage) as w:
        w.add_topic(topic, 'sensor_msgs/msg/CompressedImage' if compressed
                    else 'sensor_msgs/msg/Image')
        if info:
            w.add_topic('/camera/depth/camera_info', 'sensor_msgs/msg/CameraInfo')
        w.add_topic('/chatter', 'std_msgs/msg/String')
        for i, mm in enumerate(frames):
            t = T0 + i * 33_000_000
            stamp = t - 5_000_000  # header stamp differs from the bag timestamp
            msg = (compressed_depth_msg(mm, stamp, 'optical', ROSBAGS) if compressed
                   else depth_image_msg(mm, '16UC1', stamp, 'optical', ROSBAGS))
            w.write(topic, t, msg)
            if info:  # camera info first arrives after the first image
                w.write('/camera/depth/camera_info', t + 1,
                        camera_info_msg(INTR, stamp, 'optical', ROSBAGS))
            w.write('/chatter', t + 2, msg_class('std_msgs/msg/String')(data=f'm{i}'))


def _scans(path) -> list[tuple[int, object]]:
    with BagReader(path) as r:
        return [(t, scan_from_msg(m)) for _, t, m in r.messages(['/scan'])]


@pytest.mark.parametrize('compressed', [False, True])
def test_convert_depth_adds_scans_and_copies_every_message(tmp_path, compressed: bool) -> None:
    frames = _frames()
    src, out = tmp_path / 'in', tmp_path / 'out'
    _write_bag(src, frames, compressed=compressed)
    assert main(['convert-depth', str(src), '-o', str(out), '--reducer', 'median']) == 0
    with BagReader(src) as a, BagReader(out) as b:
        original = [(c.topic, t, bytes(raw)) for c, t, raw in a.raw()]
        copied = [(c.topic, t, bytes(raw)) for c, t, raw in b.raw() if c.topic != '/scan']
        assert copied == original
        assert b.topics['/scan'] == 'sensor_msgs/msg/LaserScan'
    scans = _scans(out)
    assert len(scans) == len(frames)
    conv = DepthToScan(DepthScanConfig(reducer='median'), INTR)
    for i, (t, scan) in enumerate(scans):
        assert t == T0 + i * 33_000_000
        assert scan.stamp_ns == t - 5_000_000
        assert scan.frame_id == 'camera_depth_frame'
        np.testing.assert_allclose(scan.ranges, conv.convert(frames[i]).ranges, rtol=1e-6)


def test_convert_depth_refuses_an_existing_output(tmp_path, capsys) -> None:
    src, out = tmp_path / 'in', tmp_path / 'out'
    _write_bag(src, _frames(1))
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert main(['convert-depth', str(src), '-o', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'exists' in err[0] and '--force' in err[0]
    assert (out / 'keep.txt').read_text() == 'mine'
    # --force replaces a bag, never a folder (or file) of the user's
    assert main(['convert-depth', str(src), '-o', str(out), '--force']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'is not a bag' in err[0]
    assert (out / 'keep.txt').read_text() == 'mine'
    mine = tmp_path / 'notes.txt'
    mine.write_text('mine')
    assert main(['convert-depth', str(src), '-o', str(mine), '--force']) == 2
    assert mine.read_text() == 'mine'
    bag = tmp_path / 'bag'
    assert main(['convert-depth', str(src), '-o', str(bag)]) == 0
    assert main(['convert-depth', str(src), '-o', str(bag), '--force']) == 0
    assert len(_scans(bag)) == 1
    # the bag's data file is named after the bag, not after the temporary it was written in
    assert sorted(p.name for p in bag.iterdir()) == ['bag.db3', 'metadata.yaml']
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.')]


def test_convert_depth_uses_the_fallback_fov_without_camera_info(tmp_path, capsys) -> None:
    src, out = tmp_path / 'in', tmp_path / 'out'
    _write_bag(src, _frames(2), info=False)
    assert main(['convert-depth', str(src), '-o', str(out), '--fallback-fov', '50']) == 0
    assert 'no camera info' in capsys.readouterr().err
    scan = _scans(out)[0][1]
    assert np.degrees(scan.angle_max - scan.angle_min) == pytest.approx(50.0)


def test_convert_depth_reports_a_missing_depth_topic_in_one_line(tmp_path, capsys) -> None:
    src = tmp_path / 'in'
    _write_bag(src, _frames(1))
    code = main(['convert-depth', str(src), '-o', str(tmp_path / 'o'), '--depth-topic', '/nope'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "'/nope'" in err[0]
    assert not (tmp_path / 'o').exists()


def test_convert_depth_refuses_a_named_camera_info_topic_the_bag_lacks(tmp_path, capsys) -> None:
    src = tmp_path / 'in'
    _write_bag(src, _frames(1))
    code = main(['convert-depth', str(src), '-o', str(tmp_path / 'o'),
                 '--info-topic', '/camera/depth/info_typo'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "'/camera/depth/info_typo'" in err[0] and "'/camera/depth/camera_info'" in err[0]
    assert not (tmp_path / 'o').exists()


def test_convert_depth_stops_on_a_strip_outside_the_images(tmp_path, capsys) -> None:
    # the images are fine, the option is wrong: one error, no bag of empty scans
    src = tmp_path / 'in'
    _write_bag(src, _frames(2))
    code = main(['convert-depth', str(src), '-o', str(tmp_path / 'o'), '--row', '70'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and 'row 70.0' in err[0] and '80 x 60' in err[0]
    assert not (tmp_path / 'o').exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.')]


def test_convert_depth_takes_the_first_calibrated_camera_info_beside_its_depth_topic(
        tmp_path, capsys) -> None:
    # An uncalibrated camera info (K all zero) first, on the depth topic's own namespace:
    # every image, those before the good info too, uses the calibrated intrinsics.
    frames = _frames(3)
    src, out = tmp_path / 'in', tmp_path / 'out'
    blank = camera_info_msg(INTR, T0, 'optical', ROSBAGS)
    blank.k = np.zeros(9)
    with BagWriter(src) as w:
        w.add_topic('/kinect/depth/image', 'sensor_msgs/msg/Image')
        w.add_topic('/kinect/depth/camera_info', 'sensor_msgs/msg/CameraInfo')
        w.write('/kinect/depth/camera_info', T0 - 2, blank)
        for i, mm in enumerate(frames):
            t = T0 + i * 33_000_000
            w.write('/kinect/depth/image', t, depth_image_msg(mm, '16UC1', t, 'optical', ROSBAGS))
            if i == 1:
                w.write('/kinect/depth/camera_info', t + 1,
                        camera_info_msg(INTR, t, 'optical', ROSBAGS))
    assert main(['convert-depth', str(src), '-o', str(out),
                 '--depth-topic', '/kinect/depth/image']) == 0
    assert 'ignored' in capsys.readouterr().err          # the blank one, met in the replay
    scans = _scans(out)
    conv = DepthToScan(DepthScanConfig(), INTR)
    assert len(scans) == 3
    for (_, scan), mm in zip(scans, frames):
        np.testing.assert_allclose(scan.ranges, conv.convert(mm).ranges, rtol=1e-6)


def test_convert_depth_writes_the_input_bags_storage(tmp_path) -> None:
    src, out = tmp_path / 'in', tmp_path / 'out'
    _write_bag(src, _frames(2), storage='mcap')
    assert main(['convert-depth', str(src), '-o', str(out)]) == 0
    with BagReader(out) as r:
        assert r.storage == 'mcap'
    assert sorted(p.name for p in out.iterdir()) == ['metadata.yaml', 'out.mcap']
    assert len(_scans(out)) == 2
    # the .mcap file given directly is read as the bag it belongs to (its messages are
    # compressed, which only the metadata says), and the output keeps mcap
    data, out2 = next(src.glob('*.mcap')), tmp_path / 'out2'
    assert main(['convert-depth', str(data), '-o', str(out2)]) == 0
    with BagReader(out2) as r:
        assert r.storage == 'mcap'
    assert len(_scans(out2)) == 2
    # an uncompressed bag's .mcap alone (its metadata.yaml lost) keeps mcap too
    plain = tmp_path / 'plain'
    with BagWriter(plain, storage='mcap', compress=False) as w:
        w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
    (plain / 'metadata.yaml').unlink()
    with BagReader(next(plain.glob('*.mcap'))) as r:
        assert r.storage == 'mcap'


def test_convert_depth_places_the_scans_frame_where_tf_static_places_the_camera(tmp_path) -> None:
    # The bag places the camera's optical frame; the scans' frame (camera_depth_frame) is added
    # level at the camera's planar pose, so `slam` on the output finds the mounting.
    from prior_slam.offline import sensor_pose_from_tf, static_transforms
    from prior_slam.sim_record import optical_rotation

    src, out = tmp_path / 'in', tmp_path / 'out'
    _mounted_camera_bag(src, _frames(2), (-0.087, 0.02, 0.3), optical_rotation(0.0))
    assert main(['convert-depth', str(src), '-o', str(out)]) == 0
    with BagReader(out) as r:
        static = static_transforms(r)
    assert sensor_pose_from_tf(static, 'camera_depth_frame') == pytest.approx((-0.087, 0.02, 0.0))
    assert static['camera_depth_frame'][0] == 'base_link'


@pytest.mark.parametrize(('options', 'want'), [
    (['--camera-height', '5'], 'is outside the image rows [0, 60): choose another camera'),
    (['--camera-height', '-0.3'], '--camera-height must be >= 0 m'),
    (['--output-frame', ''], "'output_frame' must be a frame name"),
    (['--output-frame', '/laser'], "'output_frame' must be a frame name (no leading slash)"),
    (['--scan-time', '-5'], '--scan-time must be from 0 to 10 s, got -5.0'),
])
def test_convert_depth_refuses_options_no_image_could_use_in_one_line(tmp_path, capsys,
                                                                    options, want) -> None:
    src = tmp_path / 'in'
    _write_bag(src, _frames(2))
    code = main(['convert-depth', str(src), '-o', str(tmp_path / 'o'), *options])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and want in err[0], err
    assert not (tmp_path / 'o').exists()


def test_convert_depth_camera_height_0_is_off_as_on_the_node(tmp_path) -> None:
    src = tmp_path / 'in'
    _write_bag(src, _frames(2))
    assert main(['convert-depth', str(src), '-o', str(tmp_path / 'o'),
                 '--camera-height', '0']) == 0
    assert main(['convert-depth', str(src), '-o', str(tmp_path / 'p')]) == 0
    a, b = _scans(tmp_path / 'o'), _scans(tmp_path / 'p')
    assert len(a) == 2 and all(np.array_equal(x.ranges, y.ranges, equal_nan=True)
                               for (_, x), (_, y) in zip(a, b, strict=True))


def test_convert_depth_that_converts_no_image_writes_nothing_and_says_why(tmp_path,
                                                                        capsys) -> None:
    # camera info for 40 x 30 images, images of 80 x 60: every one is dropped
    src = tmp_path / 'in'
    small = Intrinsics(fx=30.0, fy=30.0, cx=19.5, cy=14.5, width=40, height=30)
    with BagWriter(src) as w:
        w.add_topic('/camera/depth/image_raw', 'sensor_msgs/msg/Image')
        w.add_topic('/camera/depth/camera_info', 'sensor_msgs/msg/CameraInfo')
        w.write('/camera/depth/camera_info', T0 - 1, camera_info_msg(small, T0, 'o', ROSBAGS))
        for i, mm in enumerate(_frames(3)):
            w.write('/camera/depth/image_raw', T0 + i,
                    depth_image_msg(mm, '16UC1', T0 + i, 'o', ROSBAGS))
    code = main(['convert-depth', str(src), '-o', str(tmp_path / 'o')])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert "no depth image on '/camera/depth/image_raw' could be converted (3 dropped; first" \
        in err[-1], err
    assert not (tmp_path / 'o').exists()


def _mounted_camera_bag(src, frames, translation, rotation) -> None:
    """Depth images and camera info of frame 'optical', placed on /tf_static in base_link."""
    from prior_slam.conversions.pose import transform_stamped_msg

    with BagWriter(src) as w:
        w.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage')
        w.add_topic('/camera/depth/image_raw', 'sensor_msgs/msg/Image')
        w.add_topic('/camera/depth/camera_info', 'sensor_msgs/msg/CameraInfo')
        tf = transform_stamped_msg(translation, rotation, 'base_link', 'optical', T0, ROSBAGS)
        w.write('/tf_static', T0, ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
        for i, mm in enumerate(frames):
            t = T0 + (i + 1) * 33_000_000
            w.write('/camera/depth/camera_info', t, camera_info_msg(INTR, t, 'optical', ROSBAGS))
            w.write('/camera/depth/image_raw', t, depth_image_msg(mm, '16UC1', t, 'optical',
                                                                  ROSBAGS))


def _upside_down_camera_bag(src, frames) -> None:
    """The camera's optical frame on /tf_static rolled 180 deg about its optical axis (image
    turned over: its y axis points up)."""
    from prior_slam.sim_record import optical_rotation

    qx, qy, qz, qw = optical_rotation(0.0)
    _mounted_camera_bag(src, frames, (0.1, -0.05, 0.3), (qy, -qx, qw, -qz))


def test_convert_depth_places_an_upside_down_cameras_scans_turned_over(tmp_path) -> None:
    # The scans of a camera mounted upside down turn clockwise: their frame is added turned
    # over (z down), so `slam` on the output mirrors them as an upside-down scanner's.
    from prior_slam.offline import mount_chain, static_transforms

    src, out = tmp_path / 'in', tmp_path / 'out'
    _upside_down_camera_bag(src, _frames(2))
    assert main(['convert-depth', str(src), '-o', str(out)]) == 0
    with BagReader(out) as r:
        static = static_transforms(r)
    base, pose, upside_down = mount_chain(static, 'camera_depth_frame')
    assert base == 'base_link' and upside_down is True
    assert pose == pytest.approx((0.1, -0.05, 0.0), abs=1e-9)


def test_convert_depth_camera_height_counts_rows_from_the_other_side_when_upside_down(
        tmp_path) -> None:
    # A level camera 0.3 m up sees a 1 m wall band 2 m away above its centre row (v < cy);
    # upside down, its image rows are reversed, so the band is below it.
    src, out = tmp_path / 'in', tmp_path / 'out'
    mm = np.full((INTR.height, INTR.width), 2500, np.uint16)
    row = int(round(INTR.cy + INTR.fy * (1.0 - 0.3) / 2.0))       # 51: the band's row, flipped
    mm[row - 2:row + 3] = 1000
    _upside_down_camera_bag(src, [mm])
    assert main(['convert-depth', str(src), '-o', str(out), '--camera-height', '0.3',
                 '--scan-height', '4']) == 0
    (_, scan), = _scans(out)
    np.testing.assert_allclose(np.asarray(scan.ranges).min(), 1.0, rtol=1e-3)

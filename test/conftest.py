"""Shared fixtures.

DDS isolation: before any test starts DDS, discovery is kept on this host
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the user set a range) and the run takes a
ROS_DOMAIN_ID that no other run on the machine holds, so parallel runs never see each other.
Subprocesses started by tests inherit both.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from prior_slam.rosenv import isolated_test_env

DOMAIN_ID = isolated_test_env()

REPO = Path(__file__).resolve().parents[1]
DATASETS = Path(os.environ.get('PRIOR_SLAM_DATASETS', REPO.parent / 'shared' / 'datasets'))


@pytest.fixture(scope='session')
def datasets() -> Path:
    """The third-party data in ../shared/datasets; tests that need it skip without it."""
    if not (DATASETS / 'README.md').is_file():
        pytest.skip(f'third-party datasets not found at {DATASETS} '
                    '(set PRIOR_SLAM_DATASETS to their folder to run this test)')
    return DATASETS


def dataset_file(root: Path, relative: str) -> Path:
    path = root / relative
    if not path.exists():
        pytest.skip(f'dataset file {relative} not found under {root}')
    return path


@pytest.fixture
def ros_context() -> Iterator[object]:
    """One rclpy context per test (localhost discovery, this run's own domain)."""
    import rclpy

    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def spin_until() -> Callable[..., bool]:
    """spin_until(executor, predicate, timeout=10.0): spin until predicate() or timeout."""

    def _spin(executor: object, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.05)  # type: ignore[attr-defined]
        return bool(predicate())

    return _spin

"""The demo: replay the arena bag through the real nodes with both priors, score, draw, report.

For each prior (informative from the floor plan, then uninformative 0.5) :func:`run_prior`
starts a full bringup (prior_map_node, depth_to_scan_node, fastslam_node and the bag player as
separate processes talking over DDS, nodes on the bag's /clock) and, in this process, a small
rclpy node subscribed to ``map_probability`` that scores every published map against the bag's
true grid (``<BAG>_truth.yaml``): that is the F2-over-time curve. When the bag ends, bringup
stops the nodes and fastslam_node saves its map and trajectory; those files give the final F2
(:func:`prior_slam.evaluation.score_on_truth`, which wraps core.metrics.f2_score) and the pose
error against /ground_truth (core.trajectory_metrics.absolute_trajectory_error).

Everything is written into a temporary folder beside the output and renamed over it at the end,
so ``out/demo`` is never half-written; an existing ``out/demo`` is replaced only if an earlier
demo made it (or with ``force``).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from prior_slam.errors import ConfigError, OutputExistsError

PRIORS = ('informative', 'uninformative')
MARKER = '.prior_slam_demo'
REPO = Path(__file__).resolve().parents[1]


@dataclass
class DemoOptions:
    bag: Path = REPO / 'bags' / 'arena_1pp'
    output: Path = Path('out/demo')
    plan: Path = REPO / 'config' / 'plans' / 'arena.yaml'
    rate: float = 4.0
    force: bool = False
    config: Path | None = None           # bringup YAML (default: the package's)
    sets: list[str] = field(default_factory=list)
    quiet: bool = True                   # node output to a log file instead of the terminal

    def validate(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            msg = f'--rate must be > 0, got {self.rate!r}'
            raise ConfigError(msg)
        if not (self.bag / 'metadata.yaml').is_file() and not self.bag.is_file():
            msg = (f'bag {str(self.bag)!r} does not exist; record it with `prior-slam simulate '
                   f'{self.plan} -o {self.bag}` (see bags/README)')
            raise ConfigError(msg)
        if not truth_path(self.bag).is_file():
            msg = f'the true grid {str(truth_path(self.bag))!r} of bag {str(self.bag)!r} is missing'
            raise ConfigError(msg)
        if not self.plan.is_file():
            msg = f'plan {str(self.plan)!r} does not exist'
            raise ConfigError(msg)


def truth_path(bag: Path) -> Path:
    return bag.parent / f'{bag.name}_truth.yaml'


class MapScorer:
    """An rclpy node in its own context: scores every ``map_probability`` it receives."""

    def __init__(self, truth: Any, topic: str = '/map_probability') -> None:
        import rclpy
        from nav_msgs.msg import OccupancyGrid
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.truth = truth
        self.series: list[tuple[float, float]] = []   # (stamp s, F2)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('demo_map_scorer', context=self.context)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(OccupancyGrid, topic, self._on_map, qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True, name='map_scorer')
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass

    def _on_map(self, msg: Any) -> None:
        from prior_slam.conversions.grid import grid_from_msg, p_occ_from_data
        from prior_slam.conversions.time import stamp_to_ns
        from prior_slam.evaluation import Grid, score_on_truth

        data, spec = grid_from_msg(msg)
        p_occ, unknown = p_occ_from_data(data)
        score = score_on_truth(Grid(p_occ=p_occ, unknown=unknown, spec=spec), self.truth)
        self.series.append((stamp_to_ns(msg.header.stamp) * 1e-9, score.f2))

    def close(self) -> None:
        import rclpy

        rclpy.try_shutdown(context=self.context)
        self._thread.join(5.0)
        self.node.destroy_node()


def map_png(yaml_path: Path, png_path: Path) -> None:
    """A picture of a map for people: black walls, white free space, grey unknown, top up."""
    import cv2

    from prior_slam.evaluation import load_grid
    from prior_slam.io.atomic import atomic_path

    g = load_grid(yaml_path)
    shade = np.where(g.unknown, 0.5, 1.0 - g.p_occ)
    img = (np.flipud(shade) * 255.0).round().astype(np.uint8)
    with atomic_path(png_path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            msg = f'cannot write {str(png_path)!r}'
            raise OSError(msg)


def run_prior(prior: str, opts: DemoOptions, run_dir: Path, truth: Any, start_pose: np.ndarray,
              log: IO[str]) -> dict[str, Any]:
    """One bringup over the bag with ``prior``; returns its scores (the map files in run_dir)."""
    from prior_slam.bringup import BringupChoices, run_bringup

    x, y, yaw = (float(v) for v in start_pose)
    sets = [f'fastslam_node.initial_pose=[{x!r}, {y!r}, {yaw!r}]', *opts.sets]
    choices = BringupChoices(bag=str(opts.bag), rate=opts.rate,
                             plan=str(opts.plan) if prior == 'informative' else None,
                             uninformative=prior == 'uninformative',
                             output_dir=str(run_dir), sets=sets)
    scorer = MapScorer(truth)
    began = time.monotonic()
    try:
        code = run_bringup(choices, opts.config, out=log)
    finally:
        scorer.close()
    return {'code': code, 'wall_s': time.monotonic() - began, 'series': scorer.series}


def _score_run(prior: str, run_dir: Path, truth: Any, gt: np.ndarray, t0: float,
               live: dict[str, Any]) -> dict[str, Any]:
    from prior_slam.evaluation import load_grid, score_on_truth, time_average
    from prior_slam.io.trajectory import read_tum

    score = score_on_truth(load_grid(run_dir / 'map_probability.yaml'), truth)
    est = read_tum(run_dir / 'trajectory.tum')
    from prior_slam.core.trajectory_metrics import absolute_trajectory_error

    # The dense truth is interpolated at the estimate's (sparse, per filter update) times.
    ate_map = absolute_trajectory_error(gt, est, align=False)
    ate_aligned = absolute_trajectory_error(gt, est, align=True)
    series = [(t - t0, f2) for t, f2 in live['series']]
    f2s = np.array([f for _, f in series]) if series else np.array([score.f2])
    return {'prior': prior, 'f2': score.f2, 'precision': score.precision,
            'recall': score.recall, 'f2_time_average': time_average(f2s, np.arange(len(f2s))),
            'maps_scored_live': len(series),
            'ate_map_frame_m': ate_map.rmse, 'ate_aligned_m': ate_aligned.rmse,
            'rot_rmse_deg': ate_map.rot_rmse_deg, 'poses': int(len(est)),
            'bringup_exit_code': live['code'], 'wall_s': round(live['wall_s'], 1),
            'f2_over_time': [[round(t, 3), round(f, 5)] for t, f in series]}


def figure(path: Path, truth_yaml: Path, runs: dict[str, dict[str, Any]], maps: dict[str, Path],
           title: str) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from prior_slam.evaluation import load_grid
    from prior_slam.io.atomic import atomic_path

    panels = [('true grid', truth_yaml)] + [(f'{p} prior: F2 {runs[p]["f2"]:.2f}', maps[p])
                                            for p in runs]
    fig, axes = plt.subplots(1, len(panels) + 1, figsize=(4.2 * (len(panels) + 1), 4.4))
    for ax, (name, yaml_path) in zip(axes, panels):
        g = load_grid(yaml_path)
        s = g.spec
        shade = np.where(g.unknown, 0.5, 1.0 - g.p_occ)
        ax.imshow(shade, origin='lower', cmap='gray', vmin=0, vmax=1,
                  extent=(s.origin_x, s.origin_x + s.width * s.resolution,
                          s.origin_y, s.origin_y + s.height * s.resolution))
        ax.set_title(name)
        ax.set_xlabel('x (m)')
    axes[0].set_ylabel('y (m)')
    ax = axes[-1]
    for prior, run in runs.items():
        pts = np.array(run['f2_over_time'] or [[0.0, run['f2']]])
        ax.step(pts[:, 0], pts[:, 1], where='post', label=f'{prior} prior')
    ax.set_xlabel('bag time (s)')
    ax.set_ylabel('F2')
    ax.set_ylim(0, 1)
    ax.set_title('F2 over time (maps on /map_probability)')
    ax.grid(alpha=0.3)
    ax.legend(loc='lower right')
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def table(runs: dict[str, dict[str, Any]]) -> str:
    head = (f'{"prior":<14} {"F2 final":>8} {"F2 mean":>8} {"precision":>9} {"recall":>7} '
            f'{"ATE map (m)":>11} {"ATE aligned (m)":>15} {"poses":>5}')
    lines = [head, '-' * len(head)]
    for p, r in runs.items():
        lines.append(f'{p:<14} {r["f2"]:>8.3f} {r["f2_time_average"]:>8.3f} '
                     f'{r["precision"]:>9.3f} {r["recall"]:>7.3f} {r["ate_map_frame_m"]:>11.3f} '
                     f'{r["ate_aligned_m"]:>15.3f} {r["poses"]:>5d}')
    return '\n'.join(lines)


def _prepare_output(output: Path, force: bool) -> Path:
    """A fresh folder beside ``output``; refuses to replace a folder a demo did not make."""
    if output.exists() and not (output / MARKER).is_file() and not force:
        msg = (f'output {str(output)!r} exists and was not made by the demo; choose another '
               '--output or pass --force')
        raise OutputExistsError(msg)
    output.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f'.{output.name}.', dir=output.parent))


def _publish_output(tmp: Path, output: Path) -> None:
    (tmp / MARKER).write_text('made by prior-slam demo; the next demo replaces this folder\n')
    if output.exists():
        old = output.with_name(f'.{output.name}.old-{os.getpid()}')
        os.replace(output, old)
        os.replace(tmp, output)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, output)


def run_demo(opts: DemoOptions, out: IO[str] | None = None) -> int:
    from prior_slam.evaluation import load_truth
    from prior_slam.io.trajectory import write_tum
    from prior_slam.offline import pose_at_first_odometry, read_ground_truth
    from prior_slam.rosenv import claim_domain_id, ensure_localhost_discovery

    stream = out if out is not None else sys.stdout
    opts.validate()
    ensure_localhost_discovery()  # bringup gives the nodes the large-data profile
    if not os.environ.get('ROS_DOMAIN_ID'):
        # A domain of its own: a demo never mixes with another run on this machine.
        os.environ['ROS_DOMAIN_ID'] = str(claim_domain_id())
    began = time.monotonic()
    truth = load_truth(truth_path(opts.bag))
    gt = read_ground_truth(opts.bag)
    start = pose_at_first_odometry(opts.bag, gt)
    tmp = _prepare_output(opts.output, opts.force)
    try:
        write_tum(tmp / 'ground_truth.tum', gt)
        runs: dict[str, dict[str, Any]] = {}
        maps: dict[str, Path] = {}
        log_path = tmp / 'nodes.log'
        # with --verbose the nodes speak on the terminal, and nodes.log holds only the headers
        node_output = ('node output above' if not opts.quiet
                       else f'node output in {opts.output / "nodes.log"}')
        for prior in PRIORS:
            stream.write(f'demo: replaying {opts.bag} at {opts.rate:g}x through bringup with '
                         f'the {prior} prior ...\n')
            stream.flush()
            run_dir = tmp / prior
            with open(log_path, 'a', encoding='utf-8') as log:
                log.write(f'===== {prior} prior =====\n')
                log.flush()
                live = run_prior(prior, opts, run_dir, truth, start,
                                 stream if not opts.quiet else log)
            if not (run_dir / 'map_probability.yaml').is_file():
                stream.write(f'demo: the {prior} run saved no map (bringup exit code '
                             f'{live["code"]}); {node_output}\n')
                _publish_output(tmp, opts.output)
                return 1
            runs[prior] = _score_run(prior, run_dir, truth, gt, float(gt[0, 0]), live)
            maps[prior] = run_dir / 'map_probability.yaml'
            map_png(run_dir / 'map_probability.yaml', run_dir / 'map.png')
        inf, uni = runs['informative'], runs['uninformative']
        gain = {'f2_points': inf['f2'] - uni['f2'],
                'f2_relative': (inf['f2'] - uni['f2']) / uni['f2'] if uni['f2'] else None}
        wall = time.monotonic() - began
        metrics = {'bag': str(opts.bag), 'truth': str(truth_path(opts.bag)),
                   'plan': str(opts.plan), 'rate': opts.rate, 'runs': runs, 'gain': gain,
                   'wall_time_s': round(wall, 1),
                   'f2_over_time_source': 'map_probability topic, scored live in the demo'}
        (tmp / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
        figure(tmp / 'demo.png', truth_path(opts.bag), runs, maps,
               f'{opts.bag.name}: informative vs uninformative prior')
        _publish_output(tmp, opts.output)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    rel = gain['f2_relative']
    stream.write('\n' + table(runs) + '\n\n')
    stream.write(f'informative prior gain: {gain["f2_points"]:+.3f} F2 points'
                 + (f' ({100 * rel:+.0f} %)' if rel is not None else '') + '\n')
    bad = [p for p, r in runs.items() if r['bringup_exit_code'] != 0]
    if bad:
        stream.write(f'warning: bringup did not end cleanly for {bad}; see '
                     f'{"the node output above" if not opts.quiet else "nodes.log"}\n')
    stream.write(f'results in {opts.output}/ (maps, trajectories, demo.png, metrics.json'
                 f'{", nodes.log" if opts.quiet else ""}); wall time '
                 f'{time.monotonic() - began:.0f} s\n')
    return 1 if bad else 0

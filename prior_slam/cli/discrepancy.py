"""`prior-slam discrepancy RUN_DIR`: where the building differs from its drawing.

Reads RUN_DIR/map_state.npz (the prior and posterior log-odds and the observation counts, as
``prior-slam slam`` and fastslam_node's save_map write it) and writes discrepancy.png (the map
with the changed regions coloured by kind and numbered) and discrepancy.json (the regions).

With ``--known-poses BAG --prior PRIOR.yaml`` the map is made first, without localisation: the
bag's scans (or depth images through the depth-to-scan core) are mapped onto the prior at the
poses of ``--pose-topic`` (default /ground_truth: a simulator's truth, motion capture or a
localiser one trusts), and RUN_DIR/map_state.npz is written from that map.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.core.discrepancy import (CLASS_NAMES, GRID_VALUES, KIND_COLOURS, UNOBSERVED,
                                         Discrepancy, DiscrepancyConfig, analyse,
                                         known_pose_map)
from prior_slam.core.grid import expit
from prior_slam.errors import BagError, ConfigError, MapFileError
from prior_slam.io.atomic import atomic_path, refuse_existing, write_text_atomic
from prior_slam.io.mapio import load_map_state, save_map_state

_DEFAULTS = DiscrepancyConfig()
# At known poses, a share of the first scans' end points within the tolerance of a drawn wall
# below this is reported as a misplaced drawing. An exact drawing puts 80-100 % there, one
# whose building changed in view of the first scans about half; a drawing 0.2 m or 3 deg off,
# or another building's, 4-22 %.
KNOWN_POSE_FIT_WARNING = 0.35
# Grey levels (1 = white) of cells observed fewer than min_observations times.
UNOBSERVED_SHADE = 0.85
UNOBSERVED_WALL_SHADE = 0.6


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('run_dir', type=Path, metavar='RUN_DIR',
                        help='a `prior-slam slam` output directory (or a node output_dir)')
    parser.add_argument('-o', '--output-dir', type=Path, default=None,
                        help='where to write discrepancy.png/.json (default: RUN_DIR)')
    parser.add_argument('--force', action='store_true', help='replace existing outputs')
    k = parser.add_argument_group('known poses (map a bag first, without localisation)')
    k.add_argument('--known-poses', type=Path, metavar='BAG', default=None,
                   help='map this bag at the poses of --pose-topic into RUN_DIR/map_state.npz')
    k.add_argument('--prior', type=Path, metavar='YAML', default=None,
                   help='the prior made by `prior-slam prior` (required with --known-poses)')
    k.add_argument('--pose-topic', default='/ground_truth',
                   help='nav_msgs/Odometry of the robot base in the map frame (%(default)s)')
    k.add_argument('--scan-topic', default='/scan',
                   help='LaserScan topic; without it the depth images are used (%(default)s)')
    k.add_argument('--sensor-model', choices=('accurate', 'weak'), default='accurate',
                   help='inverse sensor model: 0.9/0.1 or 0.8/0.2 (%(default)s)')
    parser.add_argument('--min-observations', type=int, default=_DEFAULTS.min_observations,
                        help='readings a cell needs before it is judged (default %(default)s)')
    parser.add_argument('--evidence-threshold', type=float,
                        default=_DEFAULTS.evidence_threshold,
                        help='log-odds the readings must add against the plan '
                             '(default %(default)s)')
    parser.add_argument('--tolerance', type=float, default=_DEFAULTS.tolerance,
                        help='m: a wall this close to its drawn place, or anywhere within '
                             'its drawn thickness, is not a change (default %(default)s)')
    parser.add_argument('--merge-distance', type=float, default=_DEFAULTS.merge_distance,
                        help='m: changed cells this close form one region (default %(default)s)')
    parser.add_argument('--min-region-area', type=float, default=_DEFAULTS.min_region_area,
                        help='m^2: smaller regions are dropped (default %(default)s)')


def render_png(path: Path, disc: Discrepancy, logodds: np.ndarray, l0: np.ndarray,
               title: str = '') -> Path:
    """The observed map in grey, the unobserved drawing faded, the regions in colour.

    Observed cells (at least ``min_observations`` readings) are shaded by the posterior (black
    occupied, white free); cells not observed enough show the drawing: mid grey where it draws
    a wall, light grey elsewhere. Regions are filled in their kind's colour, boxed and numbered.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    spec = disc.spec
    grey = 1.0 - expit(logodds)
    unobserved = disc.classes == UNOBSERVED
    drawn = l0 > disc.config.prior_margin
    grey[unobserved] = UNOBSERVED_SHADE
    grey[unobserved & drawn] = UNOBSERVED_WALL_SHADE
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    for kind, colour in KIND_COLOURS.items():
        cells = np.isin(disc.labels, [r.id for r in disc.regions if r.kind == kind])
        rgb[cells] = colour
    extent = (spec.origin_x, spec.origin_x + spec.width * spec.resolution,
              spec.origin_y, spec.origin_y + spec.height * spec.resolution)
    w_m, h_m = spec.size_m
    scale = 8.0 / max(w_m, h_m)
    fig, ax = plt.subplots(figsize=(max(4.0, w_m * scale + 1.5), max(3.0, h_m * scale + 1.0)),
                           dpi=120)
    ax.imshow(rgb, origin='lower', extent=extent, interpolation='nearest')
    for r in disc.regions:
        x0, y0, x1, y1 = r.bbox
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=0.8,
                                   ec=KIND_COLOURS[r.kind]))
        ax.annotate(str(r.id), (x1, y1), color='black', fontsize=8, weight='bold',
                    bbox={'boxstyle': 'round,pad=0.15', 'fc': 'white',
                          'ec': KIND_COLOURS[r.kind], 'lw': 0.8})
    handles = [Patch(color=KIND_COLOURS['missing'], label='missing: drawn wall, seen free'),
               Patch(color=KIND_COLOURS['obstruction'],
                     label='obstruction: drawn free, seen occupied'),
               Patch(color=(UNOBSERVED_WALL_SHADE,) * 3, label='drawn wall, not observed'),
               Patch(color=(UNOBSERVED_SHADE,) * 3, label='not observed')]
    ax.legend(handles=handles, loc='upper center', bbox_to_anchor=(0.5, -0.08), ncol=2,
              fontsize=7, frameon=False)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    counts = disc.summary()
    ax.set_title(title or f'{counts["missing_regions"]} missing, '
                 f'{counts["obstruction_regions"]} obstruction regions', fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format='png')
    plt.close(fig)
    return path


def map_bag_at_known_poses(bag: Path, prior_yaml: Path, state_path: Path,
                           pose_topic: str = '/ground_truth', scan_topic: str = '/scan',
                           sensor_model: str = 'accurate',
                           tolerance: float = _DEFAULTS.tolerance) -> list[str]:
    """Map ``bag`` onto the prior at the poses of ``pose_topic``; write ``state_path``.

    Returns the warnings about the prior's fit to the scans: the check ``prior-slam slam``
    makes (core.registration.prior_fit_warning), and as the poses are known a tighter one:
    under ``KNOWN_POSE_FIT_WARNING`` of the first scans' end points within ``tolerance`` of a
    drawn wall face. A drawing that misses them is misplaced (or of another building), and
    the regions found would mark that, not a change of the building."""
    from prior_slam.core.registration import (PRIOR_FIT_SCANS, RegistrationConfig, placed_fit,
                                              prior_fit_warning)
    from prior_slam.experiments.data import read_run
    from prior_slam.io.prior_file import load_prior

    prior = load_prior(prior_yaml)
    run = read_run(bag, scan_topic=scan_topic, truth_topic=pose_topic)
    if run.truth is None:
        msg = f'bag {str(bag)!r} has no poses on {pose_topic!r} (--pose-topic)'
        raise BagError(msg)
    poses = run.sensor_poses()
    warnings = []
    if prior.walls is not None and prior.walls.any():
        fit = prior_fit_warning(prior, run.scans, poses)
        if fit is None:
            # At known poses the drawing's walls should lie within the tolerance of the end
            # points, not only within the SLAM check's generous distance.
            distance = max(tolerance, prior.spec.resolution)
            share, n = placed_fit(prior, run.scans, poses,
                                  RegistrationConfig(scans=PRIOR_FIT_SCANS,
                                                     inlier_distance=distance))
            if n >= 100 and share < KNOWN_POSE_FIT_WARNING:
                k = min(len(run.scans), PRIOR_FIT_SCANS)
                fit = (f'only {share:.0%} of the {n} end points of the first {k} scans lie '
                       f'within {distance:g} m (the tolerance) of the prior\'s walls at the '
                       f'known poses: the drawing looks misplaced (shifted, turned, at the '
                       f'wrong scale) or of another building; `prior-slam register PRIOR BAG` '
                       f'checks and corrects the placement')
        if fit is not None:
            warnings.append(f'{fit}; the regions found then mark where the drawing is '
                            f'misplaced, not where the building changed')
    grid = known_pose_map(prior.p_occ, prior.spec, run.scans, poses, sensor_model)
    state_path.parent.mkdir(parents=True, exist_ok=True)
    save_map_state(state_path, grid.logodds, grid.l0, grid.counts, grid.spec)
    return warnings


def recorded_warnings(run_dir: Path) -> list[str]:
    """The warnings a ``prior-slam slam`` run recorded in RUN_DIR/metrics.json (a misplaced
    drawing, an unplaced sensor frame...): they hold for its map, so for its discrepancy."""
    path = run_dir / 'metrics.json'
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    found = doc.get('warnings') if isinstance(doc, dict) else None
    if not isinstance(found, list):
        return []
    return [f'{w} (recorded by the run in {path})' for w in found if isinstance(w, str)]


def run(args: argparse.Namespace) -> int:
    run_dir: Path = args.run_dir
    config = DiscrepancyConfig(min_observations=args.min_observations,
                               evidence_threshold=args.evidence_threshold,
                               tolerance=args.tolerance, merge_distance=args.merge_distance,
                               min_region_area=args.min_region_area)
    out_dir: Path = args.output_dir or run_dir
    if args.known_poses is not None:
        if args.prior is None:
            raise ConfigError('--known-poses needs --prior PRIOR.yaml (the drawing to compare)')
        # Refuse before the (long) mapping, not after it.
        state_path = refuse_existing(run_dir / 'map_state.npz', args.force)
        for name in ('discrepancy.png', 'discrepancy.json'):
            refuse_existing(out_dir / name, args.force)
        warnings = map_bag_at_known_poses(args.known_poses, args.prior, state_path,
                                          args.pose_topic, args.scan_topic, args.sensor_model,
                                          config.tolerance)
    elif args.prior is not None:
        raise ConfigError('--prior is used with --known-poses BAG only (a run directory '
                          'holds its own prior in map_state.npz)')
    elif not run_dir.is_dir():
        msg = f'run directory {str(run_dir)!r} does not exist'
        raise MapFileError(msg)
    else:
        warnings = recorded_warnings(run_dir)
    state = load_map_state(run_dir / 'map_state.npz')
    if not (np.abs(state.l0) > config.prior_margin).any():
        msg = (f'map state {str(run_dir / "map_state.npz")!r} has no prior (l0 is uninformative '
               f'everywhere): run with --prior to compare against a drawing')
        raise MapFileError(msg)
    png = refuse_existing(out_dir / 'discrepancy.png', args.force)
    js = refuse_existing(out_dir / 'discrepancy.json', args.force)
    disc = analyse(state.l0, state.logodds, state.counts, state.spec, config)
    doc: dict[str, Any] = disc.to_dict()
    doc['grid_values'] = {CLASS_NAMES[c]: v for c, v in GRID_VALUES.items()}
    coverage = disc.coverage_warning()
    if coverage is not None:
        warnings.append(coverage)
    doc['warnings'] = warnings
    write_text_atomic(js, json.dumps(doc, indent=2) + '\n')
    render_png(png, disc, state.logodds, state.l0)
    s = disc.summary()
    print(f'{s["missing_regions"]} missing and {s["obstruction_regions"]} obstruction regions; '
          f'observed {disc.observed["building"]:.0%} of the drawn building '
          f'({disc.observed["walls"]:.0%} of its walls); wrote {png} and {js}')
    for r in disc.regions:
        print(f'  #{r.id} {r.kind:<11} {r.area:6.2f} m^2 at ({r.centroid[0]:.2f}, '
              f'{r.centroid[1]:.2f}) confidence {r.confidence:.2f}')
    for warning in warnings:
        print(f'warning: {warning}', file=sys.stderr)
    return 0

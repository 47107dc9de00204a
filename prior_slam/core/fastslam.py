"""Occupancy-grid FastSLAM with an informative prior (METHOD section 6, thesis Alg. 6.1/6.2).

Per accepted scan (odometry moved at least ``minimum_travel_distance`` or
``minimum_travel_heading`` since the last update):

1. every particle is moved by the odometry motion model (core/motion.py);
2. with ``proposal: scanmatch`` each particle is then refined against its own map by
   coarse-to-fine hill climbing on the likelihood field (core/scanmatch.py, GMapping's
   improved proposal); ``proposal: motion`` keeps the sampled pose (the thesis);
3. log weights grow by the measurement log-likelihood of a beam subset (likelihood field or
   beam model, core/measurement.py) on the particle's map, where prior walls count from the
   first scan;
4. the estimate is the weighted mean of the best particles (circular mean for yaw), taken
   BEFORE resampling; systematic resampling runs when N_eff < resample_threshold * N;
5. mapping: ``map_mode: shared`` integrates the scan into one map at the estimate
   (Algorithm 6.1); ``per_particle`` integrates it into every particle's own map (true RBPF),
   stored as copy-on-write patches (core/particle_maps.py).

Scans between updates get the odometry-propagated pose of the last estimate. Everything random
comes from the one numpy Generator given to the filter.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prior_slam.core.grid import LOG_ODDS_CLAMP, GridSpec
from prior_slam.core.ism import (SENSOR_MODELS, UPDATE_RULES, OccupancyGridMap, check_choice,
                                 scan_cells_many, usable_beams)
from prior_slam.core.measurement import (LikelihoodField, beam_log_likelihood, bilinear,
                                         bilinear_with_gradient, transform_points)
from prior_slam.core.motion import OdometryMotionModel, check_pose, wrap
from prior_slam.core.particle_maps import PatchedField, PatchedGrids
from prior_slam.core.resample import (effective_sample_size, normalise_log_weights,
                                      systematic_resample)
from prior_slam.core.scan import Scan
from prior_slam.core.scanmatch import gauss_newton, hill_climb
from prior_slam.errors import ConfigError, PoseError, ScanError

MAP_MODES = ('shared', 'per_particle')
PROPOSALS = ('scanmatch', 'motion')
MEASUREMENT_MODELS = ('likelihood_field', 'beam')
SCANMATCH_METHODS = ('gauss_newton', 'hill_climb')
# Automatic usable range (max_laser_range 0): this percentile of the hit ranges seen so far.
AUTO_RANGE_PERCENTILE = 99.0
_RANGE_BIN = 0.05                          # m, histogram bin of the hit ranges
_RANGE_BINS = 20000                        # up to 1 km; longer hits count in the last bin
# A scan with no return at all is refused as a blocked or failing scanner when its fan spans
# at least this much and the map holds walls within its range along this share of its beams.
BLIND_MIN_FAN = math.pi
BLIND_WALL_FRACTION = 0.5


@dataclass
class FastSlamConfig:
    """Every parameter of the filter core (config/fastslam.yaml holds the same keys)."""

    particles: int = 30
    map_mode: str = 'per_particle'
    proposal: str = 'scanmatch'
    measurement_model: str = 'likelihood_field'
    beams: int = 60                       # beams used to weight particles
    scanmatch_beams: int = 360            # beams used to scan-match (0 = every usable beam)
    resolution: float = 0.05              # m per cell (a prior's own resolution wins)
    # Odometry noise (variances per squared motion): sd 0.14 rad per rad turned and 0.05 rad
    # per m driven, 0.1 m per m driven and 0.05 m per rad turned (GMapping's srr..stt are
    # 0.1-0.2 sd per unit). The scan-matched proposal corrects each sample, so the spread only
    # needs to cover what the matcher's reach cannot; a wider one scatters particles beyond it
    # (measured on Intel: 0.05/0.01/0.05/0.01 gave 0.056-0.15 m relation error, these 0.030).
    # Where the scans fix little (a 58 deg, 3 m depth camera, no prior) every update of the
    # best particle's path carries a draw of this noise that the weights cannot undo, so the
    # path random-walks by the model's spread, not the odometry's: with a model 4x narrower
    # the localisation experiment's office runs without a prior (ATE aligned, four seeds) went
    # from 0.84 m (motion proposal) and 1.00 m (scanmatch) to 0.28 and 0.37 m (odometry
    # 0.22 m), but the MIT CSAIL laser log from 0.143 to 0.165 m (six seeds; Intel 0.028 ->
    # 0.026 m): real odometry is what these defaults are for.
    alpha1: float = 0.02                  # rotation noise from rotation
    alpha2: float = 0.0025                # rotation noise from translation (rad^2 / m^2)
    alpha3: float = 0.01                  # translation noise from translation
    alpha4: float = 0.0025                # translation noise from rotation (m^2 / rad^2)
    # Updates are gated as GMapping's are (1 m, 0.5 rad), scaled down for a sensor that sees
    # less: the gate is at most ``travel_gate_range_fraction`` of the usable range and
    # ``travel_gate_fov_fraction`` of the field of view, so consecutive updates' scans overlap
    # alike for a 180 deg, 15 m laser (1 m, 0.5 rad) and a 58 deg, 3 m Kinect scan (0.21 m,
    # 0.16 rad). Each match adds a little error, so fewer, well-overlapping updates drift less
    # (measured on MIT CSAIL: 0.2 m / 0.2 rad gave 0.80 m ATE, 1 m / 0.5 rad 0.155 m).
    minimum_travel_distance: float = 1.0  # m of odometry between updates (at most)
    minimum_travel_heading: float = 0.5   # rad of odometry between updates (at most)
    travel_gate_range_fraction: float = 0.07   # 0 = the distance gate is not scaled
    travel_gate_fov_fraction: float = 0.16     # 0 = the heading gate is not scaled
    sensor_model: str = 'accurate'
    update_rule: str = 'bayes'
    max_laser_range: float = 0.0          # m; 0 = automatic (see usable_range)
    resample_threshold: float = 0.5       # resample when N_eff < this * particles
    seed: int = 0
    sigma_hit: float = 0.1                # m, likelihood-field / beam model spread
    z_hit: float = 0.9
    z_rand: float = 0.1
    # likelihood_field model: the value at least given to a weighting beam whose end point is
    # in a cell the particle's map knows nothing of (log-odds 0, or off the grid); 0 = off (such a
    # beam scores by its distance to the nearest known wall, like one ending in known free
    # space). Without it, a scan that sees new territory scores as badly as one that
    # contradicts the map, so the weights favour particles that, by chance, turn the scan onto
    # walls already mapped. 0.55 = z_hit * 0.5 + z_rand, the model's expected value for an end
    # point whose cell is occupied with probability 0.5. Measured without a prior, four seeds,
    # ATE (no alignment) mean: simulated Kinect bags arena_1pp 0.38 -> 0.18 m, arena_3pp
    # 0.28 -> 0.16 m, office_1pp 3.6 -> 1.6 m, a Willow Garage tour 0.70 -> 0.42 m (better on
    # all 16 runs; benchmarks/kinect_bags.py); but on laser logs, where unknown end points are
    # mostly scans poking through walls into the unmapped space behind them, worse: MIT CSAIL
    # 0.139 -> 0.173 m ATE, Intel 0.028 -> 0.030 m relations error (three seeds); and, for
    # 58 deg scans alone, mixed on the localisation experiment's 3-readings-per-pose runs
    # without a prior (office 1.83 -> 3.30 m, arena 0.32 -> 0.20 m; README). Hence off by
    # default; try 0.55 for a depth camera mapping without a prior (inside a prior's outline
    # no cell is at log-odds 0, so with a prior it only touches end points outside it).
    unknown_likelihood: float = 0.0
    # The beams of one scan are not independent (neighbours see the same wall), so their
    # summed log-likelihood is far too sure of itself: weights collapse onto one particle
    # and resampling wipes out the hypotheses a later loop closure needs. The scan's
    # log-likelihood is divided by this before it enters the weights (GMapping's ogain
    # does the same; 1 = the plain product of beam likelihoods). Measured with 30 particles:
    # 10 against 1 gave Intel 0.028 against 0.032 m mean relation error, MIT CSAIL 0.20
    # against 0.46 m ATE (one of three seeds lost track with 1), and kept a Kinect tour with a
    # wrong prior on track (0.13 m against 4.1 m).
    observation_gain: float = 10.0
    likelihood_max_dist: float = 0.5      # m, cap of the distance field
    match_threshold: float = -1.0         # log-odds above which a known cell holds a scan
    scanmatch_method: str = 'gauss_newton'
    scanmatch_sigma: float = 0.05         # m, spread of the scan-matching score
    scanmatch_sigma_start: float = 0.3    # m, first spread of gauss_newton (its basin)
    scanmatch_search_turn: float = 0.2    # rad, gauss_newton first tries headings +- this
    scanmatch_min_overlap: float = 0.3    # share of matching beams a match must explain
    scanmatch_linear_step: float = 0.1    # m, first hill-climbing step
    scanmatch_angular_step: float = 0.05  # rad, first hill-climbing step
    scanmatch_levels: int = 6             # step halvings
    scanmatch_iterations: int = 6         # hill_climb: moves per level; gauss_newton: 2x
    estimate_fraction: float = 0.1        # share of best particles averaged into the estimate
    initial_map_size: float = 20.0        # m, side of the first map when there is no prior
    patch_size: int = 32                  # cells, per-particle map patch side
    max_odometry_jump: float = 2.0        # m between two consecutive odometry poses
    # m/s: a robot this fast may also have driven the time between two scans (a camera that
    # paused while the odometry went on); only what is beyond both is a jump
    max_odometry_speed: float = 2.0
    log_odds_clamp: float = LOG_ODDS_CLAMP

    _INT = ('particles', 'beams', 'scanmatch_beams', 'seed', 'scanmatch_levels',
            'scanmatch_iterations', 'patch_size')
    _CHOICES = {'map_mode': MAP_MODES, 'proposal': PROPOSALS,
                'measurement_model': MEASUREMENT_MODELS,
                'scanmatch_method': SCANMATCH_METHODS, 'sensor_model': tuple(SENSOR_MODELS),
                'update_rule': UPDATE_RULES}
    # field -> (lowest, highest) allowed, inclusive
    _RANGES = {'particles': (1, 10000), 'beams': (1, 100000), 'scanmatch_beams': (0, 100000),
               'resolution': (0.005, 2.0), 'alpha1': (0.0, 10.0), 'alpha2': (0.0, 10.0),
               'alpha3': (0.0, 10.0), 'alpha4': (0.0, 10.0),
               'minimum_travel_distance': (0.0, 100.0), 'minimum_travel_heading': (0.0, 7.0),
               'travel_gate_range_fraction': (0.0, 10.0), 'travel_gate_fov_fraction': (0.0, 10.0),
               'max_laser_range': (0.0, 1000.0), 'resample_threshold': (0.0, 1.0),
               'seed': (0, 2 ** 63 - 1), 'sigma_hit': (1e-3, 10.0), 'z_hit': (0.0, 1.0),
               'z_rand': (1e-6, 1.0), 'unknown_likelihood': (0.0, 1.0),
               'likelihood_max_dist': (0.01, 10.0),
               'observation_gain': (1.0, 1e6),
               'match_threshold': (-10.0, 10.0),
               'scanmatch_sigma': (1e-3, 10.0), 'scanmatch_sigma_start': (1e-3, 10.0),
               'scanmatch_search_turn': (0.0, 3.2),
               'scanmatch_min_overlap': (0.0, 1.0),
               'scanmatch_linear_step': (1e-4, 10.0),
               'scanmatch_angular_step': (1e-4, 3.2), 'scanmatch_levels': (0, 20),
               'scanmatch_iterations': (1, 100), 'estimate_fraction': (0.0, 1.0),
               'initial_map_size': (0.1, 10000.0), 'patch_size': (4, 1024),
               'max_odometry_jump': (0.0, 1e6), 'max_odometry_speed': (0.0, 1e3),
               'log_odds_clamp': (0.1, 100.0)}

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for name, choices in self._CHOICES.items():
            check_choice(getattr(self, name), choices, name)
        for name, (lo, hi) in self._RANGES.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                msg = f'fastslam parameter {name!r} must be a number, got {v!r}'
                raise ConfigError(msg)
            if name in self._INT and not float(v).is_integer():
                msg = f'fastslam parameter {name!r} must be an integer, got {v!r}'
                raise ConfigError(msg)
            if not (math.isfinite(v) and lo <= v <= hi):
                msg = f'fastslam parameter {name!r} must be in [{lo}, {hi}], got {v!r}'
                raise ConfigError(msg)
        if self.estimate_fraction <= 0.0:
            msg = f'fastslam parameter \'estimate_fraction\' must be > 0, got {self.estimate_fraction!r}'
            raise ConfigError(msg)

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> FastSlamConfig:
        """A config from a mapping of parameters; unknown keys raise ConfigError."""
        names = set(cls.field_names())
        unknown = sorted(set(values) - names)
        if unknown:
            msg = f'unknown fastslam parameter {unknown[0]!r} (known: {", ".join(sorted(names))})'
            raise ConfigError(msg)
        kwargs = {}
        for k, v in values.items():
            if k in cls._INT and isinstance(v, float) and v.is_integer():
                v = int(v)
            elif k not in cls._INT and k not in cls._CHOICES and isinstance(v, int) \
                    and not isinstance(v, bool):
                v = float(v)
            kwargs[k] = v
        return cls(**kwargs)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def compose(a: tuple[float, float, float] | np.ndarray, b: tuple[float, float, float]
            ) -> tuple[float, float, float]:
    """Pose a (+) b: b expressed in a's frame, returned in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap(a[2] + b[2])))


def inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def even_subset(indexes: np.ndarray, count: int) -> np.ndarray:
    """At most ``count`` of ``indexes``, evenly spread over them (all if count is 0)."""
    if count <= 0 or len(indexes) <= count:
        return indexes
    pick = np.linspace(0, len(indexes) - 1, count).round().astype(np.int64)
    return indexes[np.unique(pick)]


@dataclass
class _Beams:
    """One scan reduced to what the filter needs (sensor frame angles, robot frame points)."""

    angles: np.ndarray         # usable beams (hits and no-returns), sensor frame
    lengths: np.ndarray
    hit: np.ndarray
    max_range: float
    match_points: np.ndarray   # (B, 2) robot frame end points of the scan-matching beams
    weight_points: np.ndarray  # (B, 2) robot frame end points of the weighting beams
    weight_angles: np.ndarray  # sensor frame angles of the weighting beams (beam model)
    weight_ranges: np.ndarray  # their ranges (+inf for no return)
    extra: dict[str, Any] = field(default_factory=dict)


class FastSlam:
    """The filter: particles as arrays, one map or a map per particle.

    ``prior``: a PriorGrid (P(occupied) per cell), or any object with ``spec`` and ``l0`` (a
    map in log-odds, e.g. a saved run's, to map on from), or None (an unknown map).
    """

    def __init__(self, config: FastSlamConfig, rng: np.random.Generator | None = None,
                 prior: Any = None, initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 sensor_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        config.validate()
        self.config = config
        self.rng = rng if rng is not None else np.random.default_rng(config.seed)
        self.initial_pose = check_pose(initial_pose, 'initial_pose')
        self.sensor_pose = check_pose(sensor_pose, 'sensor_pose')
        self.motion = OdometryMotionModel(config.alpha1, config.alpha2, config.alpha3,
                                          config.alpha4)
        spec, l0 = self._initial_grid(prior)
        n = int(config.particles)
        chunk = int(config.patch_size)
        self._map = OccupancyGridMap(spec, l0, config.sensor_model, config.update_rule,
                                     config.log_odds_clamp, config.max_laser_range,
                                     grow_chunk=chunk)
        self._map.match_threshold = float(config.match_threshold)
        self._field = LikelihoodField(self._map.spec, self._map.match_occupied(),
                                      config.likelihood_max_dist)
        self._grids: PatchedGrids | None = None
        self._pfield: PatchedField | None = None
        if config.map_mode == 'per_particle':
            self._grids = PatchedGrids(self._map.spec, n, self._map.l0, chunk,
                                       config.update_rule, config.log_odds_clamp)
            if self._grids.spec != self._map.spec:
                self._map.ensure_cells(0, self._grids.spec.height - 1, 0,
                                       self._grids.spec.width - 1)
            self._pfield = PatchedField(self._grids, config.likelihood_max_dist,
                                        config.match_threshold)
            if self._grids.spec != self._map.spec:
                # the shared map's growth chunk rounded it past the patch lattice: match them
                # now, or a run whose scans all hold nothing saves a map of the wrong shape
                self._grow_grids()
        self.particle_poses = np.tile(np.asarray(self.initial_pose, dtype=np.float64), (n, 1))
        self.log_weights = np.zeros(n)
        self.pose: tuple[float, float, float] = tuple(self.initial_pose)  # type: ignore[assignment]
        self.covariance = np.zeros((3, 3))
        self._best = 0
        self._last_odom: tuple[float, float, float] | None = None    # last process() call
        self._last_odom_ns = 0                                       # ... and its scan's stamp
        self._update_odom: tuple[float, float, float] | None = None  # last update
        self._update_pose: tuple[float, float, float] = self.pose
        self._last_stamp: int | None = None
        self._gate: tuple[float, float] | None = None   # travel gate of the last usable scan
        self._range_hist = np.zeros(_RANGE_BINS, dtype=np.int64)   # hit ranges seen so far
        # every update's particle poses and resampling parents: the best particle's whole
        # path is read back through them (the RBPF's path posterior; see best_path)
        self._lineage: list[tuple[np.ndarray, np.ndarray | None,
                                  tuple[float, float, float]]] = []
        self._lineage_pending = False   # restart_clock: record the pose at the next scan
        self.stats: dict[str, Any] = {'scans': 0, 'updates': 0, 'resamples': 0,
                                      'n_eff': float(n), 'gated': 0, 'no_hits': 0,
                                      'odometry_jumps': 0, 'blind_moves': 0}

    # -- set-up --------------------------------------------------------------------------------
    def _initial_grid(self, prior: Any) -> tuple[GridSpec, np.ndarray | None]:
        exact = getattr(prior, 'l0', None)
        if exact is not None:
            # a map in log-odds already (a saved run carried on): taken as it is
            l0 = np.asarray(exact, dtype=np.float64)
            if l0.shape != prior.spec.shape:
                msg = f'starting map shape {l0.shape} does not match its grid {prior.spec.shape}'
                raise ConfigError(msg)
            if not np.isfinite(l0).all():
                raise ConfigError('starting map log-odds hold non-finite values')
            return prior.spec, l0
        if prior is not None:
            p = np.asarray(prior.p_occ, dtype=np.float64)
            spec = prior.spec
            if p.shape != spec.shape:
                msg = f'prior p_occ shape {p.shape} does not match its grid {spec.shape}'
                raise ConfigError(msg)
            if not np.isfinite(p).all():
                raise ConfigError('prior p_occ holds non-finite values')
            p = np.clip(p, 1e-4, 1.0 - 1e-4)
            l0 = np.log(p / (1.0 - p))
            l0[np.abs(p - 0.5) < 1e-9] = 0.0
            return spec, l0
        res = self.config.resolution
        cells = max(1, int(math.ceil(self.config.initial_map_size / res)))
        x0, y0 = self.initial_pose[0], self.initial_pose[1]
        ox = math.floor((x0 - cells * res / 2.0) / res) * res
        oy = math.floor((y0 - cells * res / 2.0) / res) * res
        return GridSpec(res, cells, cells, ox, oy), None

    # -- the public face -----------------------------------------------------------------------
    @property
    def map(self) -> OccupancyGridMap:
        """The estimate's map: the shared map, or the best particle's map."""
        if self._grids is None:
            return self._map
        out = OccupancyGridMap.__new__(OccupancyGridMap)
        out.__dict__.update(self._map.__dict__)
        out.logodds = self._grids.dense(self._best)
        out.l0 = self._map.l0
        out.counts = self._map.counts
        return out

    @property
    def sensor_map_pose(self) -> tuple[float, float, float]:
        return compose(self.pose, self.sensor_pose)

    def map_to_odom(self) -> tuple[float, float, float]:
        """The map -> odom transform implied by the last estimate and its odometry."""
        if self._last_odom is None:
            return (0.0, 0.0, 0.0)
        return compose(self.pose, inverse(self._last_odom))

    def propagate(self, odom_pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """The last estimate moved by the odometry since it (for scans the filter refused)."""
        odom = check_pose(odom_pose, 'odometry pose')
        if self._update_odom is None:
            return self.pose
        return compose(self._update_pose, compose(inverse(self._update_odom), odom))

    def reset_pose(self, x: float, y: float, yaw: float,
                   covariance: np.ndarray | None = None) -> None:
        """Put the particles at (x, y, yaw) in the map frame (RViz's 2D Pose Estimate).

        With a 3x3 ``covariance`` (x, y, yaw) they are drawn around it; weights reset.
        """
        pose = np.asarray(check_pose((x, y, yaw), 'reset pose'))
        n = len(self.particle_poses)
        if covariance is None:
            self.particle_poses = np.tile(pose, (n, 1))
        else:
            cov = np.asarray(covariance, dtype=np.float64)
            if cov.shape != (3, 3) or not np.isfinite(cov).all():
                msg = f'reset pose covariance must be a finite 3x3 matrix, got shape {cov.shape}'
                raise PoseError(msg)
            cov = 0.5 * (cov + cov.T)
            w, v = np.linalg.eigh(cov)
            if w.min() < -1e-9:
                raise PoseError('reset pose covariance must be positive semi-definite')
            std = v * np.sqrt(np.clip(w, 0.0, None))
            self.particle_poses = pose + self.rng.standard_normal((n, 3)) @ std.T
            self.particle_poses[:, 2] = wrap(self.particle_poses[:, 2])
        self.log_weights[:] = 0.0
        self.pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self._update_pose = self.pose
        self._update_odom = self._last_odom
        if self._last_odom is not None:
            self._record_lineage(None, self._last_odom)
        self.covariance = self._covariance(np.full(n, 1.0 / n))

    def restart_clock(self, x: float, y: float, yaw: float) -> None:
        """Time went back (a replayed bag restarted or looped, a simulator reset): the robot is
        at (x, y, yaw) in the map frame, and odometry and stamps start again from there. The
        map is kept; the next usable scan is matched against it at that pose."""
        # The old timeline's odometry must not anchor the path: reset with none, and record the
        # restart pose with the new odometry at the next usable scan.
        self._last_odom = None
        self._last_odom_ns = 0
        self.reset_pose(x, y, yaw)
        self._last_stamp = None
        self._update_odom = None
        self._lineage_pending = True

    def process(self, odom_pose: tuple[float, float, float], scan: Scan) -> bool:
        """Feed one scan with the odometry pose at its stamp; True if the filter updated."""
        odom = check_pose(odom_pose, 'odometry pose')
        if not isinstance(scan, Scan):
            msg = f'scan must be a prior_slam.core.scan.Scan, got {type(scan).__name__}'
            raise ScanError(msg)
        if self._last_stamp is not None and scan.stamp_ns and scan.stamp_ns < self._last_stamp:
            msg = (f'scan stamp_ns {scan.stamp_ns} is older than the previous scan '
                   f'({self._last_stamp}): time went backwards')
            raise ScanError(msg)
        if self._last_odom is not None:
            jump = math.hypot(odom[0] - self._last_odom[0], odom[1] - self._last_odom[1])
            dt = ((scan.stamp_ns - self._last_odom_ns) * 1e-9
                  if scan.stamp_ns and self._last_odom_ns else 0.0)
            allowed = self.config.max_odometry_jump + self.config.max_odometry_speed * dt
            if self.config.max_odometry_jump > 0 and jump > allowed:
                # Re-anchor: later scans continue from the current estimate.
                self.stats['odometry_jumps'] += 1
                self._last_odom = odom
                self._last_odom_ns = scan.stamp_ns
                self._update_odom = odom
                self._update_pose = self.pose
                self._record_lineage(None, odom)
                msg = (f'odometry pose jumped {jump:.3f} m in {dt:.2f} s since the previous '
                       f'scan (more than max_odometry_jump {self.config.max_odometry_jump} m '
                       f'+ max_odometry_speed {self.config.max_odometry_speed} m/s x the time); '
                       f'the estimate stays where it was and mapping goes on from it; scan '
                       f'dropped')
                raise PoseError(msg)
        try:
            beams = self._prepare(scan)
            self._check_blind(scan, beams, odom)
        except ScanError:
            # The scan holds nothing (a depth camera facing open space beyond its range), but
            # its odometry is good: keep following it, so the estimate moves on and the next
            # usable scan is not taken for an odometry jump.
            self._last_odom = odom
            self._last_odom_ns = scan.stamp_ns
            if self._update_odom is None:   # nothing mapped yet: the start is anchored here
                self._update_odom = odom
                self._update_pose = self.pose
                if self._lineage_pending:
                    self._record_lineage(None, odom)
                    self._lineage_pending = False
            if self.stats['updates'] > 0:
                self._move_blind(odom)
            self.pose = self.propagate(odom)
            raise
        self._gate = self.travel_gate(beams)
        if scan.stamp_ns:
            self._last_stamp = scan.stamp_ns
        self.stats['scans'] += 1
        self._last_odom = odom
        self._last_odom_ns = scan.stamp_ns
        if self.stats['updates'] == 0 or self._update_odom is None:
            # first usable scan (or the first after restart_clock): map it where the robot is
            if self._update_odom is not None and self._update_odom != odom:
                # Scans before it held nothing (or the pose was reset): the robot has moved
                # by their odometry since the start.
                self._shift_particles(compose(inverse(self._update_odom), odom))
            self._update_odom = odom
            if self._field.has_obstacles:
                # A prior holds walls already: match the first scan against them before it
                # is mapped, so a slightly wrong initial pose is corrected at once.
                self._lineage_pending = False          # _update records the pose
                self._update(beams, odom, odom)
                self._update_pose = self.pose
                self.stats['updates'] += 1
                return True
            self._integrate(beams, weights=None)
            if self._lineage_pending:
                self._record_lineage(None, odom)
            self._lineage_pending = False
            self._update_pose = self.pose
            self.stats['updates'] += 1
            return True
        delta = compose(inverse(self._update_odom), odom)
        moved = math.hypot(delta[0], delta[1])
        turned = abs(delta[2])
        gate_distance, gate_heading = self._gate
        if moved < gate_distance and turned < gate_heading:
            self.pose = compose(self._update_pose, delta)
            self.stats['gated'] += 1
            return False
        self._update(beams, self._update_odom, odom)
        self._update_odom = odom
        self._update_pose = self.pose
        self.stats['updates'] += 1
        return True

    def _move_blind(self, odom: tuple[float, float, float]) -> None:
        """Move the particles by the odometry since the last update once it passes the travel
        gate, with no measurement (the scans in between held nothing usable).

        The motion noise grows with each step's motion squared, so sampling a long blind
        stretch (a depth camera turning on the spot with nothing in its range) as one step
        would spread the particles far wider than the same motion seen in gate-sized updates.
        Measured on a simulated Kinect tour of the Willow Garage map (no prior): a 190 deg
        blind turn sampled as one step left a 20 deg heading spread (particles up to 50 deg
        off), which the first few hits resolved onto a wrong particle: 2.2-5.3 m ATE over four
        seeds against the odometry's 0.36 m; stepping at the gate gave 0.51-0.98 m. Stepping
        at the gate keeps the spread the filter has when the scans do hold readings.
        """
        if self._gate is None or self._update_odom is None:
            return
        delta = compose(inverse(self._update_odom), odom)
        if math.hypot(delta[0], delta[1]) < self._gate[0] and abs(delta[2]) < self._gate[1]:
            return
        self.particle_poses = self.motion.sample(self.particle_poses, self._update_odom, odom,
                                                 self.rng)
        self._estimate(normalise_log_weights(self.log_weights))
        self._record_lineage(None, odom)
        self._update_odom = odom
        self._update_pose = self.pose
        self.stats['blind_moves'] += 1

    def _shift_particles(self, delta: tuple[float, float, float]) -> None:
        """Move every particle (and the estimate) by ``delta`` in its own frame, noise-free."""
        p = self.particle_poses
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        self.particle_poses = np.column_stack([p[:, 0] + c * delta[0] - s * delta[1],
                                               p[:, 1] + s * delta[0] + c * delta[1],
                                               wrap(p[:, 2] + delta[2])])
        self.pose = compose(self._update_pose, delta)

    # -- one filter step -----------------------------------------------------------------------
    def usable_range(self, scan: Scan) -> float:
        """How far a no-return beam of ``scan`` (+inf, or beyond range_max) marks free space.

        ``max_laser_range`` > 0 fixes it (never beyond the scan's range_max). With 0 it follows
        the scans: the 99th percentile of every hit range seen so far (this scan included),
        never beyond range_max. A 58 deg Kinect scan whose depth stops at 3 m keeps 3 m; a
        SICK LMS reporting range_max 50-80 m in a building whose walls are at most ~15 m away
        clears ~14 m, not 80 m (GMapping's maxUrange and slam_toolbox's max_laser_range do the
        same by hand). Clearing further would grow the map by kilometres of cells no wall can
        confirm, cost time, and erase walls the beam passed unseen between them. Hits keep
        their full length up to range_max: long hits still match and map. (A fixed
        ``max_laser_range`` bounds hits too, as slam_toolbox's does.)
        """
        if self.config.max_laser_range > 0:
            return min(float(self.config.max_laser_range), scan.range_max)
        r = np.asarray(scan.ranges, dtype=np.float64)
        with np.errstate(invalid='ignore'):
            hits = r[np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max) & (r > 0)]
        if hits.size:
            bins = np.minimum((hits / _RANGE_BIN).astype(np.int64), _RANGE_BINS - 1)
            self._range_hist += np.bincount(bins, minlength=_RANGE_BINS)
        total = int(self._range_hist.sum())
        if total == 0:
            return scan.range_max
        cum = np.cumsum(self._range_hist)
        k = int(np.searchsorted(cum, AUTO_RANGE_PERCENTILE / 100.0 * total))
        return min(scan.range_max, (k + 1) * _RANGE_BIN)

    def _check_blind(self, scan: Scan, beams: _Beams, odom: tuple[float, float, float]) -> None:
        """ScanError for a wide scan with no return at all that the map contradicts.

        A scanner that sees half a turn or more and returns nothing (every beam +inf or beyond
        range) while the map holds walls within that range along most of its beams is blocked
        or failing: mapped, its beams would clear every wall around the robot (a lidar blocked
        for 8 s erased 85% of a prior's walls). A narrow depth-camera fan facing open space,
        or a wrong wall of the prior, returns nothing legitimately, and stays mapped. (Setting
        aside the no-return beams of scans that do return some was tried: on the MIT CSAIL
        laser log, whose no-returns pass glass and doorways, one seed's ATE went from 0.13 to
        1.16 m.)
        """
        if beams.hit.any() or beams.angles.size == 0:
            return
        fan = abs(scan.angle_increment) * len(scan.ranges)     # each beam its own width
        if fan < BLIND_MIN_FAN:
            return
        res = self._map.spec.resolution
        x, y, yaw = compose(self.propagate(odom), self.sensor_pose)
        a = even_subset(np.arange(beams.angles.size), int(self.config.beams))
        angles = beams.angles[a] + yaw
        r = np.arange(max(scan.range_min, res), beams.max_range, res)
        if r.size == 0:
            return
        px = x + np.cos(angles)[:, None] * r[None, :]
        py = y + np.sin(angles)[:, None] * r[None, :]
        if self._pfield is None:
            d = self._field.distances(px, py)
        else:
            pf = self._pfield
            d = bilinear(pf, pf.spec, px, py, pf.max_dist,
                         layers=np.full(len(px), self._best, dtype=np.int64))
        crossed = float((d < res).any(axis=1).mean())
        if crossed >= BLIND_WALL_FRACTION:
            msg = (f'scan field \'ranges\' holds no return within range_max '
                   f'{scan.range_max:g} m over its {math.degrees(fan):.0f} deg, yet the map has '
                   f'walls within {beams.max_range:.1f} m along {100 * crossed:.0f}% of its '
                   f'beams: a blocked or failing scanner? Not mapped, so it clears no wall')
            raise ScanError(msg)

    def travel_gate(self, beams: _Beams) -> tuple[float, float]:
        """(m, rad) of odometry that trigger the next update for this scan's sensor."""
        cfg = self.config
        distance, heading = cfg.minimum_travel_distance, cfg.minimum_travel_heading
        if cfg.travel_gate_range_fraction > 0:
            distance = min(distance, cfg.travel_gate_range_fraction * beams.extra['usable_range'])
        if cfg.travel_gate_fov_fraction > 0 and len(beams.angles) > 1:
            fov = float(beams.angles.max() - beams.angles.min())
            heading = min(heading, cfg.travel_gate_fov_fraction * fov)
        return distance, heading

    def _prepare(self, scan: Scan) -> _Beams:
        max_range = self.usable_range(scan)
        usable = max_range
        if self.config.max_laser_range > 0:     # a fixed range bounds hits too
            angles, lengths, hit = usable_beams(scan, max_range)
        else:
            angles, lengths, hit = usable_beams(scan, scan.range_max, max_range)
            max_range = max(max_range, float(lengths.max())) if lengths.size else max_range
        if angles.size == 0:
            msg = (f'scan field \'ranges\' holds no usable reading ({len(scan.ranges)} beams, '
                   f'all NaN, negative or below range_min {scan.range_min:g})')
            raise ScanError(msg)
        hits = np.flatnonzero(hit)
        m_idx = even_subset(hits, int(self.config.scanmatch_beams))
        w_idx = even_subset(hits, int(self.config.beams))
        sx, sy, syaw = self.sensor_pose

        def points(idx: np.ndarray) -> np.ndarray:
            a = angles[idx] + syaw
            r = lengths[idx]
            return np.column_stack([sx + r * np.cos(a), sy + r * np.sin(a)])

        # beam model: weight beams also include no-returns, spread over all usable beams
        wb_idx = even_subset(np.arange(len(angles)), int(self.config.beams))
        wb_ranges = np.where(hit[wb_idx], lengths[wb_idx], np.inf)
        return _Beams(angles, lengths, hit, max_range, points(m_idx), points(w_idx),
                      angles[wb_idx], wb_ranges, extra={'usable_range': usable})

    def _update(self, beams: _Beams, odom_from: tuple[float, float, float],
                odom_to: tuple[float, float, float]) -> None:
        cfg = self.config
        poses = self.motion.sample(self.particle_poses, odom_from, odom_to, self.rng)
        has_hits = len(beams.match_points) > 0
        if not has_hits:
            self.stats['no_hits'] += 1
        if has_hits and cfg.proposal == 'scanmatch' and cfg.scanmatch_levels > 0:
            sampled = poses
            if cfg.scanmatch_method == 'gauss_newton':
                poses, score = gauss_newton(self._gradient_fn(poses, beams), poses,
                                        beams.match_points, cfg.scanmatch_sigma,
                                        cfg.scanmatch_sigma_start,
                                        2 * int(cfg.scanmatch_iterations),
                                        max_step=3.0 * cfg.scanmatch_linear_step,
                                        max_turn=cfg.scanmatch_search_turn
                                        + 2.0 * cfg.scanmatch_angular_step,
                                        turn_search=cfg.scanmatch_search_turn,
                                        turn_step=cfg.scanmatch_angular_step,
                                        values=self._distance_fn(poses, beams))
                poses[:, 2] = wrap(poses[:, 2])
            else:
                poses, score = hill_climb(self._distance_fn(poses, beams), poses,
                                      beams.match_points, cfg.scanmatch_sigma,
                                      cfg.scanmatch_linear_step, cfg.scanmatch_angular_step,
                                      int(cfg.scanmatch_levels),
                                      int(cfg.scanmatch_iterations))
            # A match that explains few beams (the score is the count of beams on a wall,
            # each weighted by its fit) aligned the scan with too little of the map: a 58 deg
            # Kinect scan turned 60 deg from the last one sees nothing mapped yet. Such a
            # particle keeps its motion sample instead of snapping onto a chance alignment
            # (GMapping's minimumScore).
            weak = score < cfg.scanmatch_min_overlap * len(beams.match_points)
            if weak.any():
                poses = np.where(weak[:, None], sampled, poses)
                self.stats['weak_matches'] = self.stats.get('weak_matches', 0) + int(weak.sum())
        if has_hits:
            self.log_weights = self.log_weights + (self._log_likelihood(poses, beams)
                                                   / cfg.observation_gain)
        self.particle_poses = poses
        w = normalise_log_weights(self.log_weights)
        self._estimate(w)
        n = len(w)
        self.stats['n_eff'] = effective_sample_size(w)
        parents = None
        if self.stats['n_eff'] < cfg.resample_threshold * n:
            idx = systematic_resample(w, self.rng)
            parents = idx
            self.particle_poses = self.particle_poses[idx]
            self.log_weights = np.zeros(n)
            if self._grids is not None:
                self._grids.resample(idx)
                self._pfield.resample(idx)
            self._best = int(np.searchsorted(idx, self._best)) if self._best in idx else 0
            self.stats['resamples'] += 1
        self._record_lineage(parents, odom_to)
        self._integrate(beams, w)

    # -- the path posterior --------------------------------------------------------------------
    def _record_lineage(self, parents: np.ndarray | None,
                        odom: tuple[float, float, float]) -> None:
        """Keep this update's particle poses and resampling parents (per_particle mode only:
        a shared map's path is the filter estimate, so a long run keeps nothing extra)."""
        if self._grids is not None:
            self._lineage.append((self.particle_poses.copy(), parents, odom))

    @property
    def lineage_length(self) -> int:
        """Updates recorded so far; index k of best_path() is the k-th of them."""
        return len(self._lineage)

    def best_path(self) -> np.ndarray:
        """(K, 3) poses of the current best particle's ancestors at every recorded update.

        In ``per_particle`` mode this is the RBPF's path estimate (what GMapping reports): a
        loop closed late re-ranks whole lineages, and the winner's path is consistent with its
        map. A reset (initialpose) starts the lineage again from the reset particles.
        """
        out = np.empty((len(self._lineage), 3))
        i = self._best
        for k in range(len(self._lineage) - 1, -1, -1):
            poses, parents, _ = self._lineage[k]
            out[k] = poses[i]
            if parents is not None:
                i = int(parents[i])
        return out

    def anchor(self, odom_pose: tuple[float, float, float]) -> tuple[float, float, float, float]:
        """Where a scan just processed sits on the lineage: (last update, its odometry x, y,
        yaw), one flat row of numbers (a long run keeps one per scan)."""
        x, y, yaw = (float(v) for v in odom_pose)
        return (float(len(self._lineage) - 1), x, y, yaw)

    def lineage_trajectory(self, traj: np.ndarray, anchors: Any) -> np.ndarray:
        """``traj`` rows (t, x, y, yaw) moved onto the final best particle's path.

        ``anchors`` is one :meth:`anchor` row per ``traj`` row ((n, 4): update, odometry x, y,
        yaw): row i follows that update by the odometry since it; rows before the first
        update keep theirs.
        """
        out = np.array(traj, dtype=np.float64, copy=True)
        rows = np.asarray(anchors, dtype=np.float64).reshape(-1, 4)
        if not len(rows) or not self._lineage:
            return out
        path = self.best_path()
        k = rows[:, 0].astype(np.int64)
        use = (k >= 0) & (k < len(path))
        k = k[use]
        odom = rows[use, 1:]
        ref = np.array([entry[2] for entry in self._lineage], dtype=np.float64)[k]
        # rel = ref^-1 (+) odom, then pose = path[k] (+) rel, for every row at once
        c, s_ = np.cos(ref[:, 2]), np.sin(ref[:, 2])
        dx, dy = odom[:, 0] - ref[:, 0], odom[:, 1] - ref[:, 1]
        rx, ry = c * dx + s_ * dy, -s_ * dx + c * dy
        p = path[k]
        c, s_ = np.cos(p[:, 2]), np.sin(p[:, 2])
        out[use, 1] = p[:, 0] + c * rx - s_ * ry
        out[use, 2] = p[:, 1] + s_ * rx + c * ry
        out[use, 3] = wrap(p[:, 2] + odom[:, 2] - ref[:, 2])
        return out

    def _estimate(self, w: np.ndarray) -> None:
        n = len(w)
        k = max(1, int(round(self.config.estimate_fraction * n)))
        best = np.argsort(-w, kind='stable')[:k]
        self._best = int(best[0])
        bw = w[best]
        bw = bw / bw.sum() if bw.sum() > 0 else np.full(k, 1.0 / k)
        p = self.particle_poses[best]
        yaw = math.atan2(float(np.sum(bw * np.sin(p[:, 2]))), float(np.sum(bw * np.cos(p[:, 2]))))
        self.pose = (float(np.sum(bw * p[:, 0])), float(np.sum(bw * p[:, 1])), yaw)
        self.covariance = self._covariance(w)

    def _covariance(self, w: np.ndarray) -> np.ndarray:
        p = self.particle_poses
        d = np.column_stack([p[:, 0] - self.pose[0], p[:, 1] - self.pose[1],
                             wrap(p[:, 2] - self.pose[2])])
        return (d * w[:, None]).T @ d

    def _log_likelihood(self, poses: np.ndarray, beams: _Beams) -> np.ndarray:
        cfg = self.config
        if cfg.measurement_model == 'likelihood_field':
            x_dist = self._distance_fn(poses, beams, weights=True)
            x, y = transform_points(poses, beams.weight_points)
            d = x_dist(x, y, np.arange(len(poses)))
            p = cfg.z_hit * np.exp(-(d * d) / (2.0 * cfg.sigma_hit ** 2)) + cfg.z_rand
            if cfg.unknown_likelihood > 0:
                p = np.where(self._unknown_at(x, y), np.maximum(p, cfg.unknown_likelihood), p)
            return np.log(p).sum(axis=1)
        if self._grids is None:
            return beam_log_likelihood(self._field, poses, self.sensor_pose, beams.weight_angles,
                                       beams.weight_ranges, beams.max_range, cfg.sigma_hit,
                                       z_hit=cfg.z_hit, z_rand=cfg.z_rand)
        out = np.empty(len(poses))
        for j in range(len(poses)):
            f = self._particle_field(j)
            out[j] = beam_log_likelihood(f, poses[j:j + 1], self.sensor_pose,
                                         beams.weight_angles, beams.weight_ranges,
                                         beams.max_range, cfg.sigma_hit, z_hit=cfg.z_hit,
                                         z_rand=cfg.z_rand)[0]
        return out

    def _unknown_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(M, B) True where particle m's map holds nothing at end point (x, y): the cell is
        outside the grid or its log-odds is 0 (P(occupied) 0.5, never observed)."""
        spec = self._map.spec
        r, c = spec.world_to_cell(x, y)
        inside = (r >= 0) & (r < spec.height) & (c >= 0) & (c < spec.width)
        rc, cc = np.where(inside, r, 0), np.where(inside, c, 0)
        if self._grids is None:
            l = self._map.logodds[rc, cc]
        else:
            l = self._grids.values(np.arange(len(x))[:, None], rc, cc)
        return ~inside | (np.abs(l) < 1e-3)

    # -- distance fields -----------------------------------------------------------------------
    def _distance_fn(self, poses: np.ndarray, beams: _Beams, weights: bool = False):  # noqa: ANN202
        if self._pfield is None:
            field_ = self._field
            return lambda x, y, rows: field_.distances(x, y)
        pf = self._pfield
        return lambda x, y, rows: bilinear(pf, pf.spec, x, y, pf.max_dist, layers=rows)

    def _gradient_fn(self, poses: np.ndarray, beams: _Beams):  # noqa: ANN202
        if self._pfield is None:
            dist, spec, cap = self._field.dist, self._field.spec, self._field.max_dist
            return lambda x, y, rows: bilinear_with_gradient(dist, spec, x, y, cap)
        pf = self._pfield
        return lambda x, y, rows: bilinear_with_gradient(pf, pf.spec, x, y, pf.max_dist,
                                                         layers=rows)

    def _particle_field(self, j: int) -> LikelihoodField:
        pf = self._pfield
        assert pf is not None
        out = LikelihoodField.__new__(LikelihoodField)
        out.spec, out.max_dist, out.dist = pf.spec, pf.max_dist, pf.dense(j)
        out.has_obstacles = bool((out.dist < pf.max_dist).any())
        return out

    # -- mapping -------------------------------------------------------------------------------
    def _integrate(self, beams: _Beams, weights: np.ndarray | None) -> None:
        est_sensor = compose(self.pose, self.sensor_pose)
        self._map.integrate_beams(beams.angles, beams.lengths, beams.hit, beams.max_range,
                                  est_sensor)
        if self._grids is None:
            m = self._map
            self._field.refresh(m.spec, m.logodds, m.flip_window,
                                lambda w: m.match_occupied(window=w))
            return
        grids = self._grids
        if grids.spec != self._map.spec:
            self._grow_grids()
        poses = self.particle_poses
        sx, sy, syaw = self.sensor_pose
        c, s_ = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        sensors = np.column_stack([poses[:, 0] + c * sx - s_ * sy, poses[:, 1] + s_ * sx + c * sy,
                                   poses[:, 2] + syaw])

        def cells() -> tuple[np.ndarray, ...]:
            return scan_cells_many(grids.spec, sensors, beams.angles, beams.lengths, beams.hit,
                                   beams.max_range, self.config.sensor_model, grids.l0)

        layers, rows, cols, delta = cells()
        if rows.size and (rows.min() < 0 or cols.min() < 0 or rows.max() >= grids.spec.height
                          or cols.max() >= grids.spec.width):
            self._map.ensure_cells(int(rows.min()), int(rows.max()), int(cols.min()),
                                   int(cols.max()))
            self._grow_grids()
            layers, rows, cols, delta = cells()     # the same cells on the grown lattice
        flips = grids.update_many(layers, rows, cols, delta,
                                  threshold=self.config.match_threshold)
        pf = self._pfield
        assert pf is not None
        pf.refresh(*flips)
        self.stats['patches'] = grids.stored_patches()
        self.stats['field_patches'] = pf.stored_patches()
        self.stats['map_bytes'] = grids.patch_bytes() + pf.patch_bytes()

    def _grow_grids(self) -> None:
        grids = self._grids
        assert grids is not None
        m = self._map.spec
        g = grids.spec
        r_lo = int(round((m.origin_y - g.origin_y) / g.resolution))
        c_lo = int(round((m.origin_x - g.origin_x) / g.resolution))
        grids.ensure_cells(r_lo, r_lo + m.height - 1, c_lo, c_lo + m.width - 1)
        if grids.spec != m:
            # the patch lattice rounded up further: make the shared map match it exactly
            dr = int(round((m.origin_y - grids.spec.origin_y) / g.resolution))
            dc = int(round((m.origin_x - grids.spec.origin_x) / g.resolution))
            self._map.ensure_cells(-dr, grids.spec.height - dr - 1, -dc,
                                   grids.spec.width - dc - 1)
        grids.l0 = self._map.l0
        assert self._pfield is not None
        self._pfield.follow_growth()

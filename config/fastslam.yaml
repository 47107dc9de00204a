# FastSLAM core parameters (prior_slam.core.fastslam.FastSlamConfig).
# `prior-slam slam --config` reads the same file; keys the core does not know are node keys.
/**/fastslam_node:
  ros__parameters:
    # Particles and proposal
    particles: 30
    map_mode: 'per_particle'             # per_particle (RBPF, closes loops) | shared (thesis Alg. 6.1, faster)
    proposal: 'scanmatch'
    estimate_fraction: 0.1
    resample_threshold: 0.5
    seed: 0
    # Motion model (odometry, sample_motion_model_odometry)
    alpha1: 0.02
    alpha2: 0.0025
    alpha3: 0.01
    alpha4: 0.0025
    minimum_travel_distance: 1.0       # m (at most; see travel_gate_range_fraction)
    minimum_travel_heading: 0.5        # rad (at most; see travel_gate_fov_fraction)
    travel_gate_range_fraction: 0.07  # distance gate <= this x usable range (0 = off)
    travel_gate_fov_fraction: 0.16    # heading gate <= this x field of view (0 = off)
    max_odometry_jump: 2.0            # m, plus max_odometry_speed x the time between scans
    max_odometry_speed: 2.0           # m/s
    # Measurement model
    measurement_model: 'likelihood_field'
    beams: 60
    sigma_hit: 0.1
    z_hit: 0.9
    z_rand: 0.1
    unknown_likelihood: 0.0           # floor for end points in never-observed cells (0 = off; 0.55 for a depth camera without a prior)
    observation_gain: 10.0            # a scan's log-likelihood / this enters the weights
    likelihood_max_dist: 0.5
    match_threshold: -1.0             # known cells above this log-odds hold a scan (hit once, missed once: yes)
    # Scan matching (improved proposal)
    scanmatch_beams: 360
    scanmatch_method: 'gauss_newton'   # gauss_newton (sub-cell, default) | hill_climb (GMapping)
    scanmatch_sigma: 0.05
    scanmatch_sigma_start: 0.3
    scanmatch_search_turn: 0.2
    scanmatch_linear_step: 0.1
    scanmatch_angular_step: 0.05
    scanmatch_levels: 6
    scanmatch_iterations: 6
    # Mapping (METHOD sections 3 and 4)
    resolution: 0.05
    sensor_model: 'accurate'
    update_rule: 'bayes'
    max_laser_range: 0.0             # 0 = automatic: no-return beams clear to the 99th pct of hits
    log_odds_clamp: 10.0
    initial_map_size: 20.0
    patch_size: 32
    # --- fastslam_node only (topics are remapped with -r, e.g. -r scan:=/camera/scan) ---
    # Frames (REP 105)
    map_frame: 'map'
    odom_frame: 'odom'
    base_frame: 'base_link'
    # Publishing
    map_update_interval: 2.0          # s between map / discrepancy publications
    transform_publish_period: 0.05    # s between map -> odom publications (0 = after each scan)
    publish_particles: true
    # Odometry buffer
    odom_buffer_duration: 5.0         # s of odometry kept to interpolate scans
    transform_timeout: 0.5            # s a scan may lead the newest odometry before it is dropped
    odom_max_jump: 1.0                # m between consecutive odometry messages read as a jump
    odom_max_gap: 1.0                 # s between odometry messages: scans inside a longer gap are dropped
    odom_max_speed: 2.0               # m/s driven between two messages is not a jump
    # Robot and start
    sensor_pose: [0.0, 0.0, 0.0]      # scan frame in base_frame [x, y, yaw] (tf2 wins if present)
    sensor_upside_down: false         # scanner mounted upside down (tf2 wins if present)
    initial_pose: [0.0, 0.0, 0.0]     # robot in the map frame at the first odometry or scan
    # Prior
    prior_file: ''                    # a prior YAML from `prior-slam prior`; '' = prior_map topic
    wait_for_prior: false
    subscribe_scans_after_prior: false  # with wait_for_prior: subscribe scan once the prior is in
    # Carrying on a saved run (its output_dir); its map and last pose replace prior and start
    resume_from: ''
    resume_odometry: true             # add the drive since the saved pose (false: odom reset)
    # Saving (save_map service and shutdown)
    output_dir: 'prior_slam_map'
    overwrite: false
    # Discrepancy map (published with a prior)
    discrepancy.min_observations: 3
    discrepancy.evidence_threshold: 3.0
    discrepancy.tolerance: 0.1
    discrepancy.merge_distance: 0.1
    discrepancy.min_region_area: 0.01

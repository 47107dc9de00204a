# FastSLAM core parameters (prior_slam.core.fastslam.FastSlamConfig).
# `prior-slam slam --config` reads the same file; keys the core does not know are node keys.
fastslam_node:
  ros__parameters:
    # Particles and proposal
    particles: 30
    map_mode: 'shared'
    proposal: 'scanmatch'
    estimate_fraction: 0.1
    resample_threshold: 0.5
    seed: 0
    # Motion model (odometry, sample_motion_model_odometry)
    alpha1: 0.05
    alpha2: 0.01
    alpha3: 0.05
    alpha4: 0.01
    minimum_travel_distance: 0.2
    minimum_travel_heading: 0.2
    max_odometry_jump: 2.0
    # Measurement model
    measurement_model: 'likelihood_field'
    beams: 60
    sigma_hit: 0.1
    z_hit: 0.9
    z_rand: 0.1
    likelihood_max_dist: 0.5
    # Scan matching (improved proposal)
    scanmatch_beams: 180
    scanmatch_sigma: 0.05
    scanmatch_linear_step: 0.1
    scanmatch_angular_step: 0.05
    scanmatch_levels: 6
    scanmatch_iterations: 6
    # Mapping (METHOD sections 3 and 4)
    resolution: 0.05
    sensor_model: 'accurate'
    update_rule: 'bayes'
    max_laser_range: 0.0
    log_odds_clamp: 10.0
    initial_map_size: 20.0
    patch_size: 32

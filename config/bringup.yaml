# prior-slam bringup: which nodes run, with which parameter files and per-node overrides.
# Paths in `params_file` are relative to this file; a parameter value starting with `$config/`
# is made absolute from this file's folder. Arena defaults: the bundled 3 x 4 m building.
# Overrides on the command line win: prior-slam bringup --set fastslam_node.particles=50
bringup:
  nodes:
    prior_map_node:
      params_file: prior_map.yaml
      parameters:
        plan: $config/plans/arena.yaml
      outputs: [/prior_map]
    depth_to_scan_node:
      params_file: depth_to_scan.yaml
      # The Kinect's topics on a TurtleBot (openni / freenect drivers) and in the bundled bags.
      remap:
        depth/image_raw: /camera/depth/image_raw
        depth/camera_info: /camera/depth/camera_info
        depth/image_raw/compressedDepth: /camera/depth/image_raw/compressedDepth
      # Subscribe the images only once fastslam_node's scan reader is matched: the player
      # waits for subscribers on the images, so it waits for the whole chain (else the first
      # images' scans could go to a reader not yet discovered, lost without a word).
      parameters:
        wait_for_subscriber: true
      inputs: [/camera/depth/image_raw, /camera/depth/camera_info]
      outputs: [/scan]
    fastslam_node:
      params_file: fastslam.yaml
      parameters:
        # The Kinect of a TurtleBot 2 (and of the bundled bags) sits 8.7 cm behind the base
        # centre; used when tf2 is not installed (it is not on PyPI).
        sensor_pose: [-0.087, 0.0, 0.0]
        # prior_map_node is part of this bringup and always publishes a prior (0.5 everywhere
        # when uninformative): wait for it, so the first scans are not mapped without it.
        wait_for_prior: true
        # ... and subscribe the scans only once it has come: depth_to_scan_node subscribes the
        # images only once the scans have a reader, and the player waits for that, so a
        # replayed bag begins once the prior is in (under load it came after the first scans).
        subscribe_scans_after_prior: true
      inputs: [/scan, /odom]
      outputs: [/map, /map_probability, /pose, /trajectory, /particles, /map_to_odom]

  # Nodes dropped by --no-depth (the robot or the bag already has /scan), and with them the
  # parameters that describe the depth camera (a laser robot's scanner sits elsewhere; left
  # at its default, fastslam_node warns that the scans' frame is not placed).
  depth_nodes: [depth_to_scan_node]
  depth_parameters: [fastslam_node.sensor_pose]

  # Which parameters the command-line options set ('node.param' takes the option's value,
  # 'node.param=value' a fixed one).
  options:
    plan: [prior_map_node.plan, prior_map_node.prior=, prior_map_node.mode=informative]
    prior: [prior_map_node.prior, prior_map_node.plan=]
    uninformative: [prior_map_node.mode=uninformative]
    output_dir: [fastslam_node.output_dir]

  # Applied to every node when a bag is replayed: nodes follow the bag's /clock.
  with_bag:
    parameters:
      use_sim_time: true

  player:
    params_file: bag_player.yaml

  supervisor:
    # Fast DDS profile with shared memory big enough for depth images and UDP on the loopback
    # only (used with localhost discovery when no profile of your own is set).
    dds_large_data: true
    stop_timeout: 30.0   # s a node has to save its map after SIGINT before SIGTERM
    linger: 1.5          # s after the bag ends before the nodes are stopped (queued scans)

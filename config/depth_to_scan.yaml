# depth_to_scan_node: Kinect depth images -> sensor_msgs/LaserScan (the thesis's strip average).
# Run: depth_to_scan_node --ros-args --params-file config/depth_to_scan.yaml \
#        -r depth/image_raw:=/camera/depth/image_raw \
#        -r depth/camera_info:=/camera/depth/camera_info
/**/depth_to_scan_node:
  ros__parameters:
    # --- the strip of rows reduced to one range per column ---
    scan_row: -1              # centre row (pixels); -1 = principal point row cy
    scan_height: 20           # rows in the strip (thesis: 20 of 480)
    # mounting geometry: camera_height > 0 picks the row seeing target_height at target_distance
    camera_height: 0.0        # m, level camera; 0 = use scan_row
    target_height: 1.0        # m, wall band above furniture
    target_distance: 2.0      # m
    upside_down: false        # camera rolled 180 deg about its optical axis (rows reversed)
    reducer: mean             # mean (thesis) | median | min (depthimage_to_laserscan)
    min_valid: 1              # fewer valid pixels in a column -> NaN (no data)

    # --- ranges (REP 117: NaN no data, +inf nothing within range_max, -inf too close) ---
    range_min: 0.4            # m (Kinect v1)
    range_max: 3.0            # m (thesis)
    depth_scale: 0.001        # m per unit of 16UC1 depth (REP 118 millimetres)

    # --- output ---
    output_frame: camera_depth_frame
    scan_time: 0.033333       # s between scans (30 Hz Kinect)

    # --- camera model ---
    use_fallback_fov: false   # convert images before any camera info arrives
    fallback_fov_deg: 58.0    # only without camera info (Kinect v1 nominal)

    # --- input ---
    use_compressed: false     # true: depth/image_raw/compressedDepth (CompressedImage)
    wait_for_subscriber: false  # true: subscribe the inputs only once scan has a reader (bringup)

# bag_player_node: replay a rosbag2 (sqlite3 / mcap) or ROS 1 bag over DDS with /clock.
# Run: bag_player_node --ros-args --params-file config/bag_player.yaml -p bag:=bags/arena_1
#  or: prior-slam play bags/arena_1 --rate 2
/**/bag_player_node:
  ros__parameters:
    # --- what to play (bag is set on the command line)
    start_offset: 0.0        # s of the bag to skip; latched messages before it are still sent
    rate: 1.0                # playback speed factor
    loop: false
    exit_on_end: true        # shut the node down when the bag ends
    # --- time
    clock: true              # publish /clock for nodes with use_sim_time
    clock_rate_hz: 100.0     # wall-clock Hz
    # --- QoS: reliable; transient_local for topics recorded latched and these
    latch_topics: [/tf_static, /map]
    # --- start and end
    wait_timeout: 10.0       # s to wait for subscribers on wait_for_subscribers
    ack_timeout: 5.0         # s to wait at the end until every message is acknowledged

"""Thin rclpy nodes, one module per node, each with main(). setup.py installs one executable each."""

NODES = ('prior_map_node', 'depth_to_scan_node', 'fastslam_node', 'bag_player_node')

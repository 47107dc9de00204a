"""Thin rclpy nodes, one module per node, each with main(). setup.py installs one executable each."""

NODES = ('prior_map_node', 'depth_to_scan_node', 'fastslam_node', 'bag_player_node')

# Each node's parameters that name what it reads as it starts: 'file', 'folder' or 'file or
# folder'. bringup checks them before it starts anything (here, not in the node modules, so
# planning need not import numpy and the nodes' code).
INPUT_PATHS = {
    'prior_map_node': {'plan': 'file', 'prior': 'file'},
    'fastslam_node': {'prior_file': 'file', 'resume_from': 'folder'},
    'bag_player_node': {'bag': 'file or folder'},
}

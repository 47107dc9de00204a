# prior_map_node: publishes the floor plan's informative prior as a latched OccupancyGrid.
# Set exactly one of `plan` or `prior`, on the command line (-p plan:=/path/to/plan.yaml) or
# in a copy of this file; a relative path is read from the working directory the node starts
# in, so give an absolute one on a robot. (Bringup sets the plan itself: config/bringup.yaml.)
/**/prior_map_node:
  ros__parameters:
    # --- input
    plan: ''                             # floor-plan YAML: image, resolution, origin [x, y, yaw]
    prior: ''                            # or a saved prior / nav2 map YAML, published as it is
    # --- prior (p_wall, p_space: probability the cell is EMPTY, as in the thesis)
    mode: informative                    # informative | uninformative (0.5 everywhere)
    extraction: extracted                # extracted (walls only) | as_is (every dark pixel)
    p_wall: 0.2
    p_space: 0.9
    resolution: 0.05                     # metres per cell
    wall_fraction: 0.0                   # wall cell if this fraction of it is wall; 0: any pixel
    outside: unknown                     # outside the building outline: unknown (-1) | space
    keep_away: clamp                     # clamp to [0.1, 0.9] | multiply by 0.9
    allow_unusual: false
    max_door_width: 1.5                  # m: gaps the building outline bridges (a wide entrance:
                                         # raise it; the node warns when the outline leaks)
    # --- output
    frame_id: map
    topic: prior_map

"""File formats: map YAML + image, floor-plan YAML, bags, trajectories, CARMEN logs."""

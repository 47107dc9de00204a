"""prior_slam: occupancy-grid FastSLAM that starts from the building's floor plan."""

__version__ = '0.1.0'

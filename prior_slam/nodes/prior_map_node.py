"""prior_map_node: publishes the floor plan's prior as a latched nav_msgs/OccupancyGrid.

Builds the prior once at start from ``plan`` (a floor-plan YAML) or loads ``prior`` (a saved
prior or any nav2 map YAML), and publishes it on ``topic`` with KeepLast(1), reliable,
transient_local, so a subscriber that joins late still gets it. data = round(100 * P(occupied)),
-1 where unknown. A live parameter set is checked and the prior rebuilt before it is accepted;
an invalid value is refused and the old prior stays.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

from prior_slam.core.grid import occupancy_values
from prior_slam.core.prior import (KEEP_AWAY, OUTSIDE, PRIOR_MODES, PriorConfig, PriorGrid,
                                   build_prior)
from prior_slam.core.walls import MODES as EXTRACTIONS
from prior_slam.core.walls import plan_wall_config
from prior_slam.errors import ConfigError, PriorSlamError
from prior_slam.nodes.common import (add_choice_validator, check_choice, declare, declared_names,
                                     run_node, widen_live_sets)

CHOICES = {'mode': PRIOR_MODES, 'extraction': EXTRACTIONS, 'outside': OUTSIDE,
           'keep_away': KEEP_AWAY}
# the parameters a prior built from 'plan' is made with; a saved 'prior' is published as it is
PLAN_ONLY = ('mode', 'extraction', 'p_wall', 'p_space', 'resolution', 'wall_fraction',
             'outside', 'keep_away', 'allow_unusual', 'max_door_width')
PARAMS = ('plan', 'prior', 'mode', 'extraction', 'p_wall', 'p_space', 'resolution',
          'wall_fraction', 'outside', 'keep_away', 'allow_unusual', 'max_door_width',
          'frame_id', 'topic')


def make_prior(values: dict[str, Any]) -> PriorGrid:
    """The prior the parameter ``values`` describe (raises PriorSlamError on bad values)."""
    for name, allowed in CHOICES.items():
        check_choice(name, values[name], allowed)
    plan, prior = str(values['plan']), str(values['prior'])
    if bool(plan) == bool(prior):
        msg = ("set exactly one of parameter 'plan' (floor-plan YAML) or 'prior' (saved prior "
               f'YAML), got plan={plan!r}, prior={prior!r}')
        raise ConfigError(msg)
    if not str(values['frame_id']):
        raise ConfigError("parameter 'frame_id' must not be empty")
    if prior:
        from prior_slam.io.prior_file import load_prior

        return load_prior(Path(prior))
    from prior_slam.io.plan import load_plan

    cfg = PriorConfig(resolution=float(values['resolution']),
                      wall_fraction=float(values['wall_fraction']),
                      p_wall=float(values['p_wall']), p_space=float(values['p_space']),
                      keep_away=values['keep_away'], outside=values['outside'],
                      mode=values['mode'], extraction=values['extraction'],
                      allow_unusual=bool(values['allow_unusual']),
                      max_door_width=float(values['max_door_width']))
    drawing = load_plan(Path(plan))
    # the plan YAML's own walls: section, as `prior-slam prior` reads it
    cfg = dataclasses.replace(cfg, walls=plan_wall_config(drawing))
    cfg.validate()
    return build_prior(drawing, cfg)


def _node_class() -> type:
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    class PriorMapNode(Node):  # type: ignore[misc]
        def __init__(self, **kwargs: Any) -> None:
            super().__init__('prior_map_node', **kwargs)
            self._declare_parameters()
            self._values = {n: self.get_parameter(n).value for n in PARAMS}
            self.prior = make_prior(self._values)          # start-up failure: one line, exit 2
            self._pending: PriorGrid | None = None
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self._pub = self.create_publisher(_occupancy_grid_type(), self._values['topic'], qos)
            add_choice_validator(self, CHOICES, self._check)
            widen_live_sets(self)
            self.add_post_set_parameters_callback(self._after_set)
            self.publish()

        def _declare_parameters(self) -> None:
            d = PriorConfig()
            declare(self, 'plan', '', 'floor-plan YAML (image, resolution, origin); or set prior')
            declare(self, 'prior', '', 'a saved prior / nav2 map YAML to publish as it is')
            declare(self, 'mode', d.mode, 'informative (from the plan) or uninformative (0.5)',
                    choices=PRIOR_MODES)
            declare(self, 'extraction', d.extraction,
                    'walls extracted from the drawing, or the drawing as_is', choices=EXTRACTIONS)
            declare(self, 'p_wall', d.p_wall, 'P(cell is EMPTY) of wall cells (thesis convention)',
                    0.0, 1.0)
            declare(self, 'p_space', d.p_space, 'P(cell is EMPTY) of free cells in the building',
                    0.0, 1.0)
            declare(self, 'resolution', d.resolution, 'grid cell size (m)', 0.001, 10.0)
            declare(self, 'wall_fraction', d.wall_fraction,
                    'a cell is a wall if this fraction of it is wall (0: any wall pixel)', 0.0, 1.0)
            declare(self, 'outside', d.outside,
                    'prior outside the building outline: unknown (-1) or space', choices=OUTSIDE)
            declare(self, 'keep_away', d.keep_away,
                    'keep P off 0 and 1: clamp to [0.1, 0.9] or multiply by 0.9', choices=KEEP_AWAY)
            declare(self, 'allow_unusual', False,
                    'accept p_wall / p_space outside 0 < p_wall < 0.5 < p_space < 1')
            declare(self, 'max_door_width', d.max_door_width,
                    'gaps the building outline bridges (m)', 0.0, 100.0)
            declare(self, 'frame_id', 'map', 'frame of the published grid', read_only=True)
            declare(self, 'topic', 'prior_map', 'topic of the prior grid', read_only=True)

        def _check(self, new: dict[str, Any]) -> str | None:
            values = {**self._values, **{k: v for k, v in new.items() if k in self._values}}
            shaping = sorted(k for k in new if k in PLAN_ONLY)
            if values['prior'] and shaping:
                # accepted, it would change nothing and get_parameters would report a value
                # the published grid was not made with
                return (f"parameter {shaping[0]!r} shapes a prior built from 'plan'; 'prior' "
                        f'is set (a saved grid, published as it is), so it would have no '
                        f"effect: set 'plan' instead, or rebuild the prior file")
            try:
                self._pending = make_prior(values)
            except PriorSlamError as err:
                self._pending = None
                return str(err)
            return None

        def _after_set(self, params: list[Any]) -> None:
            for p in params:
                if p.name in self._values:
                    self._values[p.name] = p.value
            if self._pending is not None:
                self.prior = self._pending
                self._pending = None
                self.publish()

        def publish(self) -> None:
            from prior_slam.conversions.grid import grid_to_msg

            data = occupancy_values(self.prior.p_occ, self.prior.unknown)
            stamp = self.get_clock().now().nanoseconds
            self._pub.publish(grid_to_msg(data, self.prior.spec, self._values['frame_id'], stamp))
            s = self.prior.spec
            self.get_logger().info(
                f'published prior {s.width} x {s.height} cells of {s.resolution} m on '
                f'{self._pub.topic_name}')
            if self._values['plan'] and not self._values['prior'] \
                    and self._values['mode'] == 'informative':
                from prior_slam.core.outline import prior_warnings

                extent = (s.width * s.resolution, s.height * s.resolution)
                for warning in prior_warnings(self.prior.walls, self.prior.inside, extent,
                                              float(self._values['max_door_width']),
                                              option='the max_door_width parameter',
                                              resolution_option="the plan's resolution"):
                    self.get_logger().warning(warning)

    return PriorMapNode


def _occupancy_grid_type() -> Any:
    from nav_msgs.msg import OccupancyGrid

    return OccupancyGrid


def create_node(**kwargs: Any) -> Any:
    """A PriorMapNode (rclpy must be initialised); kwargs go to rclpy's Node."""
    return _node_class()(**kwargs)


def parameter_names() -> tuple[str, ...]:
    """The parameters the node declares, learnt without starting it."""
    return declared_names(_node_class()._declare_parameters)


def main(args: list[str] | None = None) -> int:
    return run_node(create_node, args)


if __name__ == '__main__':
    sys.exit(main())

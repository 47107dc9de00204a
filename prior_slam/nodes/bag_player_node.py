"""bag_player_node: replay a rosbag2 (sqlite3, mcap) or ROS 1 bag over DDS, with /clock.

A thin adapter over :mod:`prior_slam.player`: it declares the parameters, builds the player once,
plays in a thread while the node spins, prints a summary, and shuts itself down when the bag
ends (unless ``loop``). ``ros2 bag play`` is not on PyPI; this is its replacement here.
"""
from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from prior_slam.nodes.common import declare, declared_names, run_node

NAME = 'bag_player_node'


def declare_parameters(node: Any) -> dict[str, Any]:
    """Declare the player's parameters on ``node``; their values by name."""
    from prior_slam.player import DEFAULT_LATCH_TOPICS

    return {
        'bag': declare(node, 'bag', '', 'rosbag2 directory (sqlite3 / mcap) or ROS 1 '
                       '.bag file to play', read_only=True),
        'rate': declare(node, 'rate', 1.0, 'playback speed factor (2.0 = twice real '
                        'time)', 0.01, 100.0, read_only=True),
        'start_offset': declare(node, 'start_offset', 0.0, 'seconds of the bag to skip '
                                'at the start', 0.0, 1e7, read_only=True),
        'topics': declare(node, 'topics', [''], 'topics to play (empty: all)',
                          read_only=True),
        'remap': declare(node, 'remap', [''], "topic remappings 'from:=to'",
                         read_only=True),
        'loop': declare(node, 'loop', False, 'play the bag again and again',
                        read_only=True),
        'clock': declare(node, 'clock', True, 'publish /clock (rosgraph_msgs/Clock) for '
                         'nodes with use_sim_time', read_only=True),
        'clock_rate_hz': declare(node, 'clock_rate_hz', 100.0, '/clock publishing rate '
                                 '(wall-clock Hz)', 1.0, 10000.0, read_only=True),
        'latch_topics': declare(node, 'latch_topics', list(DEFAULT_LATCH_TOPICS),
                                'topics published transient_local even if the bag did '
                                'not record them latched', read_only=True),
        'wait_for_subscribers': declare(node, 'wait_for_subscribers', [''],
                                        'topics that need a subscriber before playing '
                                        'starts (bounded by wait_timeout)',
                                        read_only=True),
        'wait_timeout': declare(node, 'wait_timeout', 10.0, 'seconds to wait for '
                                'wait_for_subscribers', 0.0, 3600.0, read_only=True),
        'ack_timeout': declare(node, 'ack_timeout', 5.0, 'seconds to wait at the end '
                               'until subscribers acknowledged every message',
                               0.0, 3600.0, read_only=True),
        'exit_on_end': declare(node, 'exit_on_end', True, 'shut the node down when the '
                               'bag ends', read_only=True),
    }


def parameter_names() -> tuple[str, ...]:
    """The parameters the node declares, learnt without starting it."""
    return declared_names(declare_parameters)


def make_node(**kwargs: Any) -> Any:
    from rclpy.node import Node

    from prior_slam.errors import PriorSlamError
    from prior_slam.player import BagPlayer, config_from_parameters

    class BagPlayerNode(Node):
        def __init__(self) -> None:
            super().__init__(NAME, **kwargs)
            values = declare_parameters(self)
            self._exit_on_end = bool(values.pop('exit_on_end'))
            config = config_from_parameters(values)
            self.player = BagPlayer(self, config, on_finished=self._finished)
            names = ', '.join(sorted({t.out_topic for t in self.player.tracks.values()}))
            self.get_logger().info(
                f'playing {config.bag} at rate {config.rate:g} from '
                f'{config.start_offset:g} s: {names or "no topics"}')
            self._errors = PriorSlamError
            self.player.start()

        def _finished(self) -> None:
            if self.player.error is not None:
                self.get_logger().error(f'playback failed: {self.player.error}')
            if self._exit_on_end:
                self.context.try_shutdown()

        def on_shutdown(self) -> None:
            self.player.stop()
            print(self.player.summary(), flush=True)
            err = self.player.error
            if err is not None:
                raise err if isinstance(err, self._errors) else RuntimeError(str(err))

    return BagPlayerNode()


def main(args: Sequence[str] | None = None) -> int:
    from prior_slam.player import ensure_large_data_transport
    from prior_slam.rosenv import ensure_localhost_discovery

    ensure_localhost_discovery()
    ensure_large_data_transport()  # depth images reach best-effort subscribers whole
    return run_node(make_node, args)


if __name__ == '__main__':
    sys.exit(main())

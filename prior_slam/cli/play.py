"""`prior-slam play BAG`: replay a bag over DDS with /clock (bag_player_node from the shell)."""
from __future__ import annotations

import argparse
import sys
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', help='rosbag2 directory (sqlite3 / mcap) or ROS 1 .bag file')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (default 1.0 = recorded timing)')
    parser.add_argument('--start', type=float, default=0.0, metavar='S',
                        help='seconds of the bag to skip (default 0)')
    parser.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                        help='play only these topics (default: all)')
    parser.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                        help='publish topic FROM as TO')
    parser.add_argument('--loop', action='store_true', help='play again and again')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument('--clock-rate', type=float, default=100.0, metavar='HZ',
                        help='/clock rate in wall-clock Hz (default 100)')
    parser.add_argument('--wait-for', nargs='+', default=[], metavar='TOPIC',
                        help='start only when these topics have a subscriber (10 s at most)')


def parameters(args: argparse.Namespace) -> dict[str, Any]:
    """The bag_player_node parameters the arguments stand for."""
    from prior_slam.player import parse_remaps

    parse_remaps(args.remap)  # refuse a bad remap before DDS starts
    values: dict[str, Any] = {'bag': str(args.bag), 'rate': float(args.rate),
                              'start_offset': float(args.start), 'loop': bool(args.loop),
                              'clock': not args.no_clock,
                              'clock_rate_hz': float(args.clock_rate)}
    if args.topics:
        values['topics'] = list(args.topics)
    if args.remap:
        values['remap'] = list(args.remap)
    if args.wait_for:
        values['wait_for_subscribers'] = list(args.wait_for)
    return values


def run(args: argparse.Namespace) -> int:
    from prior_slam.nodes.bag_player_node import make_node
    from prior_slam.nodes.common import run_node
    from prior_slam.player import PlayerConfig, ensure_large_data_transport
    from prior_slam.rosenv import ensure_localhost_discovery

    values = parameters(args)
    PlayerConfig(bag=values['bag'], rate=values['rate'], start_offset=values['start_offset'],
                 clock_rate_hz=values['clock_rate_hz'])  # ranges, with the CLI's names

    def factory() -> Any:
        from rclpy.parameter import Parameter

        overrides = [Parameter(name, value=value) for name, value in values.items()]
        return make_node(parameter_overrides=overrides)

    ensure_localhost_discovery()
    ensure_large_data_transport()
    sys.argv[0] = 'prior-slam play'   # the name a refusal before the node exists is printed with
    return run_node(factory, ['prior-slam-play'])

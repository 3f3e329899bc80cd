"""`rvt-ros play DIR`: replay a bag into a ROS graph, with /clock.

    rvt-ros play BAG [--rate 1.0] [--topics T ...] [--no-clock] [--clock-hz 100] [--loop]
                     [--wait-subscribers SECONDS]

Every recorded topic (or those given) is published raw (the recorded CDR bytes, nothing decoded) at
the bag's log times scaled by --rate, with the QoS it was recorded with: transient-local topics
(camera_info, pose, /sim/episode, statuses) stay latched for late joiners. /clock (rosgraph_msgs/Clock)
carries the bag's time at --clock-hz, so nodes with use_sim_time follow the bag. A recorded /clock is
not replayed (ours replaces it). --wait-subscribers waits up to that long for every topic to have a
subscriber before the first message (for recorders and tests that join late).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
from rosgraph_msgs.msg import Clock

from rvt_ros.core import topics
from rvt_ros.data.bag import BagError, is_latched, open_reader
from rvt_ros.ros.common import sec_to_stamp
from rvt_ros.ros.nodes.recorder_node import message_class
from rvt_ros.ros.qos import LATCHED, RELIABLE, reliable


def _qos(connection):
    if is_latched(connection.ext.offered_qos_profiles):
        return LATCHED
    return reliable(100)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rvt-ros play", description="replay a bag into a graph, with /clock")
    ap.add_argument("bag", help="a bag folder")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    ap.add_argument("--topics", nargs="+", help="only these topics")
    ap.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    ap.add_argument("--clock-hz", type=float, default=100.0)
    ap.add_argument("--loop", action="store_true", help="play again from the start until Ctrl-C")
    ap.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                    help="wait up to S seconds for every topic to have a subscriber before playing")
    ap.add_argument("--linger", type=float, default=1.0, metavar="S",
                    help="keep the publishers up S seconds after the last message (reliable delivery of the tail)")
    args = ap.parse_args(argv)
    if args.rate <= 0:
        print("rvt-ros play: --rate must be > 0", file=sys.stderr)
        return 2



    try:
        reader = open_reader(Path(args.bag))
        reader.open()
    except (BagError, FileNotFoundError) as e:
        print(f"rvt-ros play: {e}", file=sys.stderr)
        return 1
    rclpy.init(args=["rvt-ros-play"])
    node = rclpy.create_node("bag_player")
    counts: dict[str, int] = {}
    try:
        conns = [c for c in reader.connections
                 if c.topic != topics.CLOCK and c.msgcount > 0 and (not args.topics or c.topic in args.topics)]
        if not conns:
            print(f"rvt-ros play: no topics to play in {args.bag}", file=sys.stderr)
            return 1
        pubs = {}
        for c in conns:
            if c.topic not in pubs:
                pubs[c.topic] = node.create_publisher(message_class(c.msgtype), c.topic, _qos(c))
        clock = None if args.no_clock else node.create_publisher(Clock, topics.CLOCK, RELIABLE)
        deadline = time.monotonic() + args.wait_subscribers
        waited = list(pubs.values()) + ([clock] if clock is not None else [])  # use_sim_time nodes need /clock too
        while time.monotonic() < deadline and not all(p.get_subscription_count() > 0 for p in waited):
            time.sleep(0.05)
        time.sleep(0.3)  # let discovery finish for subscribers that just matched
        print(f"playing {args.bag}: {len(pubs)} topics, {reader.duration * 1e-9:.2f} s at rate {args.rate}")
        period = 1.0 / args.clock_hz
        while True:
            wall0, bag0 = time.monotonic(), reader.start_time
            last_clock = -1.0

            def wait_until(t_ns: int) -> None:
                nonlocal last_clock
                while True:
                    now = time.monotonic()
                    bag_now = bag0 + int((now - wall0) * args.rate * 1e9)
                    if clock is not None and now - last_clock >= period:
                        clock.publish(Clock(clock=sec_to_stamp(min(bag_now, t_ns) * 1e-9)))
                        last_clock = now
                    if bag_now >= t_ns:
                        return
                    time.sleep(min(period, (t_ns - bag_now) * 1e-9 / args.rate))

            for c, t_ns, raw in reader.messages(connections=conns):
                wait_until(t_ns)
                pubs[c.topic].publish(bytes(raw))
                counts[c.topic] = counts.get(c.topic, 0) + 1
            if not args.loop:
                break
        if clock is not None:
            clock.publish(Clock(clock=sec_to_stamp(reader.end_time * 1e-9)))
        time.sleep(max(0.0, args.linger))  # reliable delivery of the tail before the publishers go away
    except KeyboardInterrupt:
        pass
    finally:
        reader.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    print(f"published {sum(counts.values())} messages: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())

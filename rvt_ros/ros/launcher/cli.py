"""`rvt-ros launch`: start a profile's nodes; Ctrl-C or SIGTERM stops them all."""
from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from rvt_ros.ros.launcher.profiles import Profile, shipped_profiles
from rvt_ros.ros.launcher.supervisor import Launcher


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="rvt-ros launch",
        description="Start the nodes of a launch profile; Ctrl-C or SIGTERM stops them all.",
        epilog="example: rvt-ros launch sim_cameras sim_node.task:=stack_blocks camera_node.rate_hz:=10.0",
    )
    parser.add_argument("profile", nargs="?", help="shipped profile name or YAML path")
    parser.add_argument("overrides", nargs="*", metavar="NODE.PARAM:=VALUE", help="parameter overrides (VALUE is YAML)")
    parser.add_argument("--list", action="store_true", help="list the shipped profiles and exit")
    parser.add_argument("--print", dest="dry_run", action="store_true", help="print the node commands and exit")
    parser.add_argument("--log-dir", help="folder for node logs (default: a new one under /tmp/rvt_ros_launch)")
    parser.add_argument("--domain", type=int, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else a free one)")
    parser.add_argument("--quiet", action="store_true", help="do not forward node output (logs only)")
    parser.add_argument("--stop-timeout", type=float, default=10.0, help="seconds per stop signal (default 10)")
    args = parser.parse_intermixed_args(argv)

    if args.list or not args.profile:
        for name in shipped_profiles():
            print(f"{name:<20} {Profile.load(name).description}")
        return 0 if args.list else 2
    try:
        launcher = Launcher(
            args.profile, args.overrides, domain_id=args.domain, log_dir=args.log_dir,
            output="log" if args.quiet else "screen", stop_timeout=args.stop_timeout,
        )  # fmt: skip
    except (ValueError, KeyError) as e:
        print(f"rvt-ros launch: {e}", file=sys.stderr)
        return 2
    if args.dry_run:
        launcher.log_dir = Path(args.log_dir or "/tmp/rvt_ros_launch/print")
        launcher.log_dir.mkdir(parents=True, exist_ok=True)
        for name in launcher.nodes:
            print(" ".join(launcher.command(name)))
        return 0

    stop = threading.Event()

    def on_signal(*_):
        if stop.is_set():  # a second Ctrl-C: no more grace periods
            launcher.hurry()
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)
    launcher.start()
    if args.quiet:
        for name in launcher.nodes:
            print(f"[launch] {name:<14} pid {launcher.pid(name)}  domain {launcher.domain_id}  log {launcher.log_path(name)}")
        sys.stdout.flush()
    while not stop.is_set() and not launcher.wait(0.2):
        pass
    if stop.is_set():
        print("[launch] stopping", flush=True)
    launcher.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())

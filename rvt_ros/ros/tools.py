"""ROS client tools of the `rvt-ros` command (PyPI has no `ros2` CLI): say, topics, echo, param, reset.

Each function takes argv (list of str) and returns an exit code: 0 done, 1 the graph did not answer as
asked (no subscriber, no such topic/node/service, a rejected value), 2 bad usage. They work on the
ROS_DOMAIN_ID of the environment, with the shipped Fast DDS profile unless one is set already.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import sys
import time

import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import topics as topic_names  # tools.topics is the `rvt-ros topics` command
from rvt_ros.core.images import decode_image
from rvt_ros.ros.diagnostics import ERROR, LEVEL_NAMES, PERIOD_S, STALE
from rvt_ros.ros.env import node_env
from rvt_ros.ros.qos import RELIABLE, reliable


# ------------------------------------------------------------------------------------------ plumbing
@contextlib.contextmanager
def ros_client(tool: str):
    """(node, executor) of a short-lived rclpy client on its own context; shut down on exit."""
    os.environ.update(node_env(None))  # Fast DDS profile + ament prefix; the domain stays as set
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node(
        f"rvt_ros_{tool}_{os.getpid()}", context=context, enable_rosout=False, start_parameter_services=False
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def spin_until(executor, predicate, timeout: float | None) -> bool:
    """Spin `executor` until `predicate()` is true (True) or `timeout` seconds pass (False; None = never)."""
    deadline = None if timeout is None else time.monotonic() + timeout
    while not predicate():
        if deadline is not None and time.monotonic() >= deadline:
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


def _domain() -> str:
    return os.environ.get("ROS_DOMAIN_ID", "0 (unset)")


def _err(text: str) -> int:
    print(f"rvt-ros: {text}", file=sys.stderr)
    return 1


RESEND_S = 2.0  # seconds between resends of an unanswered idempotent request


def _call(node, executor, srv_type, name: str, request, timeout: float, resend_s: float | None = None):
    """Call a service; returns the response, or None after printing why there is none.

    `resend_s`: for idempotent requests, send again every `resend_s` seconds until one is answered.
    A request goes to the servers matched at that moment; when a node has just respawned, the graph
    can still hold the dead one's endpoint, and a request sent to it alone is never answered.
    """
    client = node.create_client(srv_type, name)
    if not spin_until(executor, client.service_is_ready, timeout):
        _err(f"no service {name} after {timeout:g} s (ROS_DOMAIN_ID={_domain()}); is the node running?")
        return None
    deadline = time.monotonic() + timeout  # for the answer, as long again
    futures = [client.call_async(request)]
    while True:
        left = deadline - time.monotonic()
        wait = left if resend_s is None else min(left, resend_s)
        if spin_until(executor, lambda: any(f.done() for f in futures), max(wait, 0.0)):
            return next(f for f in futures if f.done()).result()
        if time.monotonic() >= deadline:
            _err(f"{name} did not answer within {timeout:g} s")
            return None
        futures.append(client.call_async(request))


def resolve_type(type_name: str):
    """'sensor_msgs/msg/Image' -> the message class."""
    package, _, name = type_name.rpartition("/")
    return getattr(importlib.import_module(package.replace("/", ".")), name)


# ------------------------------------------------------------------------------- publishing once
class AllSubscribersMatched:
    """A predicate: every subscription the graph reports on `pub`'s topic (those whose QoS can match
    it) has matched `pub`, at least one; `discovery_s` have passed since it was made; and neither
    those counts nor the graph's nodes have changed for the last `settle_s`.

    A reliable, volatile message reaches only the readers matched when it is sent, and discovery
    finds the other participants one at a time: publishing once the first has matched loses the
    message for the rest (a recorder beside the expert). With the shipped Fast DDS profile (a
    participant announced every 0.5 s) the expert_demo graph and a recorder appeared to a new
    participant within 1.4 s on a loaded 2-core machine, hence the defaults (rvt_ros/config/fastdds.xml
    has the measurement). Call it repeatedly while spinning."""

    def __init__(self, node, pub, discovery_s: float = 2.0, settle_s: float = 0.5):
        self.node, self.pub, self.discovery_s, self.settle_s = node, pub, discovery_s, settle_s
        self.start = self.since = time.monotonic()
        self.counts: tuple = ()

    def expected(self) -> int:
        """Subscriptions on the topic in the graph that the publisher's QoS can match: a reliable
        reader needs a reliable writer, a transient-local one a transient-local writer. (rclpy's
        qos_check_compatible reads the graph's "infinite" deadline as one set, and refuses all.)"""
        qos = self.pub.qos_profile
        return sum(
            not (i.qos_profile.reliability == ReliabilityPolicy.RELIABLE and qos.reliability == ReliabilityPolicy.BEST_EFFORT)
            and not (i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.durability == DurabilityPolicy.VOLATILE)
            for i in self.node.get_subscriptions_info_by_topic(self.pub.topic_name)
        )

    def matched(self) -> int:
        return self.pub.get_subscription_count()

    def __call__(self) -> bool:
        counts = (self.matched(), self.expected(), len(self.node.get_node_names_and_namespaces()))
        now = time.monotonic()
        if counts != self.counts:
            self.counts, self.since = counts, now
        settled = now - self.start >= self.discovery_s and now - self.since >= self.settle_s
        return settled and counts[0] > 0 and counts[0] >= counts[1]

    def describe(self) -> str:
        """Who subscribes, for an error message: 'k of n matched (node_a, node_b)'."""
        names = sorted({i.node_name for i in self.node.get_subscriptions_info_by_topic(self.pub.topic_name)})
        return f"{self.matched()} of {self.expected()} subscriber(s) matched ({', '.join(names) or 'none in the graph'})"


def publish_to_all(node, executor, pub, msg, timeout: float) -> int:
    """Publish `msg` once, after every subscriber in the graph has matched (AllSubscribersMatched),
    and wait until each has acknowledged it; the whole takes at most `timeout` seconds.
    Returns how many subscribers received it. Raises TimeoutError, saying why, when nobody or not
    everybody matched (nothing is sent then) or when not everybody acknowledged."""
    deadline = time.monotonic() + timeout
    ready = AllSubscribersMatched(node, pub)
    if not spin_until(executor, ready, timeout):
        if ready.matched() == 0 and ready.expected() == 0:
            raise TimeoutError(f"nobody subscribes to {pub.topic_name} after {timeout:g} s (ROS_DOMAIN_ID={_domain()})")
        raise TimeoutError(f"{pub.topic_name}: {ready.describe()} after {timeout:g} s; nothing sent")
    pub.publish(msg)
    receivers = ready.matched()
    if not pub.wait_for_all_acked(Duration(nanoseconds=int(max(0.0, deadline - time.monotonic()) * 1e9))):
        raise TimeoutError(f"{pub.topic_name}: sent, but not every one of {receivers} subscriber(s) acknowledged within {timeout:g} s")
    return receivers


# ---------------------------------------------------------------------------------------------- say
def say(argv: list[str]) -> int:
    """Publish a language command (std_msgs/String) to every subscriber of the topic."""
    parser = argparse.ArgumentParser(prog="rvt-ros say", description="Publish a language command on /rvt/command.")
    parser.add_argument("text", nargs="+", help="the command, e.g. \"stack the red block on the green one\"")
    parser.add_argument("--topic", default=topic_names.COMMAND, help=f"topic (default {topic_names.COMMAND})")
    parser.add_argument("--timeout", type=float, default=10.0,
                        help="seconds for the whole: every subscriber matched, the message sent and acknowledged (default 10)")
    args = parser.parse_args(argv)
    text = " ".join(args.text)
    with ros_client("say") as (node, executor):
        pub = node.create_publisher(String, args.topic, RELIABLE)
        try:
            receivers = publish_to_all(node, executor, pub, String(data=text), args.timeout)
        except TimeoutError as e:
            hint = "; start policy_node or expert_node first" if str(e).startswith("nobody") else ""
            return _err(f"{e}{hint}")
        print(f"sent {text!r} on {args.topic}: received by {receivers} subscriber(s)")
    return 0


# ------------------------------------------------------------------------------------------- topics
def topics(argv: list[str]) -> int:
    """List the topics of the graph with their types."""
    parser = argparse.ArgumentParser(prog="rvt-ros topics", description="List topics and their types.")
    # Fast DDS participants re-announce every 3 s, so one missed announcement costs up to 3 s.
    parser.add_argument("--wait", type=float, default=3.0, help="seconds of discovery before listing (default 3)")
    parser.add_argument("-v", "--verbose", action="store_true", help="also show publisher and subscriber counts")
    args = parser.parse_args(argv)
    with ros_client("topics") as (node, executor):
        # Discovery is asynchronous: wait `--wait` s, and on until nothing new has appeared for 0.5 s
        # (at most twice as long), so that a slow participant on a loaded machine is still listed.
        start = last_change = time.monotonic()
        seen: set = set()

        def settled() -> bool:
            nonlocal last_change
            now = time.monotonic()
            names = {name for name, _ in node.get_topic_names_and_types()}
            if names != seen:
                seen.clear()
                seen.update(names)
                last_change = now
            return now - start >= args.wait and (now - last_change >= 0.5 or now - start >= 2 * args.wait)

        spin_until(executor, settled, None)
        found = sorted(node.get_topic_names_and_types())
        width = max((len(name) for name, _ in found), default=0)
        for name, types in found:
            line = f"{name.ljust(width)}  {', '.join(types)}"
            if args.verbose:
                line += f"  ({node.count_publishers(name)} pub, {node.count_subscribers(name)} sub)"
            print(line)
    if not found:
        print(f"no topics on ROS_DOMAIN_ID={_domain()}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------------------------- echo
def diag(argv: list[str]) -> int:
    """The latest /diagnostics status of every node, as a table; exit 1 if any is ERROR or STALE."""
    parser = argparse.ArgumentParser(prog="rvt-ros diag", description="Print the latest /diagnostics status of every node.")
    parser.add_argument("--wait", type=float, default=3 * PERIOD_S, help=f"seconds to listen (default {3 * PERIOD_S:g})")
    parser.add_argument("-v", "--verbose", action="store_true", help="also print each status's values")
    args = parser.parse_args(argv)
    latest: dict[str, object] = {}
    with ros_client("diag") as (node, executor):
        node.create_subscription(DiagnosticArray, topic_names.DIAGNOSTICS, lambda m: latest.update({st.name: st for st in m.status}), reliable(50))
        spin_until(executor, lambda: False, args.wait)
    if not latest:
        return _err(f"no {topic_names.DIAGNOSTICS} within {args.wait:g} s (ROS_DOMAIN_ID={_domain()}); is a graph running?")
    width = max(len(name) for name in latest)
    for name in sorted(latest):
        st = latest[name]
        print(f"{name.ljust(width)}  {LEVEL_NAMES.get(st.level, '?'):<5}  {st.message}")
        if args.verbose:
            for kv in st.values:
                print(f"{'':{width}}    {kv.key} = {kv.value}")
    return 1 if any(st.level in (ERROR, STALE) for st in latest.values()) else 0


LIFECYCLE_VERBS = ("get", "configure", "activate", "deactivate", "cleanup", "shutdown")


def lifecycle(argv: list[str]) -> int:
    """Read or change a managed node's lifecycle state (its ~/get_state and ~/change_state services)."""
    parser = argparse.ArgumentParser(prog="rvt-ros lifecycle", description="Read or change a managed node's lifecycle state.")
    parser.add_argument("node", help="node name, e.g. policy_node")
    parser.add_argument("verb", nargs="?", default="get", choices=LIFECYCLE_VERBS, help="get (default) or a transition")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the node's services (default 10)")
    args = parser.parse_args(argv)
    node_name = "/" + args.node.lstrip("/")
    with ros_client("lifecycle") as (node, executor):
        got = _call(node, executor, GetState, f"{node_name}/get_state", GetState.Request(), args.timeout, RESEND_S)
        if got is None:
            return 1
        before = got.current_state.label
        if args.verb == "get":
            print(f"{args.node}: {before}")
            return 0
        label = f"{before}_shutdown" if args.verb == "shutdown" else args.verb
        request = ChangeState.Request()
        request.transition.label = label
        answer = _call(node, executor, ChangeState, f"{node_name}/change_state", request, args.timeout)
        if answer is None:
            return 1
        after = _call(node, executor, GetState, f"{node_name}/get_state", GetState.Request(), args.timeout, RESEND_S)
        now = after.current_state.label if after is not None else "?"
        if not answer.success:
            return _err(f"{args.node}: {args.verb} refused or failed in state {before!r}; now {now!r} (its log and /diagnostics say why)")
        print(f"{args.node}: {before} -> {now}")
        return 0


def summarize_array(a: np.ndarray) -> str:
    """'shape (H, W, C) dtype min .. max mean ..', NaNs counted (NaN means "no return" in depth)."""
    text = f"shape {tuple(a.shape)} {a.dtype}"
    if a.size == 0:
        return text + " (empty)"
    finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a
    if finite.size:
        text += f" min {finite.min():.6g} max {finite.max():.6g} mean {finite.mean():.6g}"
    if a.dtype.kind == "f":
        text += f" nan {int(np.isnan(a).sum())}"
    return text


def _format_image(msg, indent: str) -> list[str]:
    lines = [f"{indent}header: stamp {msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d} frame {msg.header.frame_id!r}"]
    try:
        lines.append(f"{indent}image: {msg.width}x{msg.height} {msg.encoding}, {summarize_array(decode_image(msg))}")
    except ValueError as e:
        lines.append(f"{indent}image: {msg.width}x{msg.height} {msg.encoding}, {len(msg.data)} bytes ({e})")
    return lines


def format_message(msg, indent: str = "", max_items: int = 16) -> list[str]:
    """A message as YAML-like lines. Images are summarized (shape, encoding, min/max), long arrays and
    byte blobs are shortened, so that a camera topic prints a few lines per frame."""
    if type(msg).__name__ == "Image" and hasattr(msg, "encoding") and hasattr(msg, "step"):
        return _format_image(msg, indent)
    lines = []
    for field, field_type in msg.get_fields_and_field_types().items():
        value = getattr(msg, field)
        if hasattr(value, "get_fields_and_field_types"):
            lines.append(f"{indent}{field}:")
            lines += format_message(value, indent + "  ", max_items)
        elif isinstance(value, (bytes, bytearray, memoryview)) or (
            field_type.startswith(("sequence<uint8", "sequence<octet", "uint8[", "octet[")) and len(value) > max_items
        ):
            lines.append(f"{indent}{field}: <{len(value)} bytes>")
        elif isinstance(value, (list, tuple, np.ndarray)) or type(value).__name__ == "array":
            items = list(value)
            if items and hasattr(items[0], "get_fields_and_field_types"):
                lines.append(f"{indent}{field}: ({len(items)} items)")
                for item in items[:max_items]:
                    sub = format_message(item, indent + "    ", max_items)
                    lines.append(f"{indent}  - " + sub[0].lstrip() if sub else f"{indent}  - {{}}")
                    lines += sub[1:]
                if len(items) > max_items:
                    lines.append(f"{indent}  ... {len(items) - max_items} more")
            else:
                shown = ", ".join(_scalar(v) for v in items[:max_items])
                more = f", ... ({len(items)} items)" if len(items) > max_items else ""
                lines.append(f"{indent}{field}: [{shown}{more}]")
        else:
            lines.append(f"{indent}{field}: {_scalar(value)}")
    return lines


def _scalar(v) -> str:
    if isinstance(v, float) or isinstance(v, np.floating):
        return "nan" if math.isnan(v) else f"{float(v):.6g}"
    if isinstance(v, str):
        return v if v and "\n" not in v and len(v) < 2000 else repr(v)
    return str(v.item() if isinstance(v, np.generic) else v)


def _subscriber_qos(node, topic: str) -> QoSProfile:
    """A QoS that matches every publisher of `topic`: transient-local if they all are (so a latched
    message arrives), reliable if they all are."""
    infos = node.get_publishers_info_by_topic(topic)
    all_reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE if all_reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def echo(argv: list[str]) -> int:
    """Print the messages of a topic (type resolved from the graph; images summarized)."""
    parser = argparse.ArgumentParser(prog="rvt-ros echo", description="Print messages of a topic.")
    parser.add_argument("topic")
    parser.add_argument("-n", type=int, default=0, help="exit after N messages (default: run until Ctrl-C)")
    parser.add_argument("--once", action="store_true", help="same as -n 1")
    parser.add_argument("--type", help="message type, e.g. sensor_msgs/msg/Image (default: from the graph)")
    parser.add_argument("--timeout", type=float, help="give up (exit 1) after this many seconds without the messages")
    parser.add_argument("--discovery", type=float, default=10.0, help="seconds to wait for the topic (default 10)")
    parser.add_argument("--max-items", type=int, default=16, help="array items shown per field (default 16)")
    args = parser.parse_args(argv)
    count = 1 if args.once else args.n
    topic = args.topic if args.topic.startswith("/") else "/" + args.topic
    with ros_client("echo") as (node, executor):
        types: list[str] = []

        def discovered() -> bool:
            types[:] = dict(node.get_topic_names_and_types()).get(topic, [])
            return bool(types) and node.count_publishers(topic) > 0

        found = spin_until(executor, discovered, args.discovery)
        type_name = args.type or (types[0] if types else None)
        if type_name is None:
            known = ", ".join(sorted(n for n, _ in node.get_topic_names_and_types())) or "none"
            return _err(f"no topic {topic} after {args.discovery:g} s (ROS_DOMAIN_ID={_domain()}); topics: {known}")
        try:
            msg_type = resolve_type(type_name)
        except (ImportError, AttributeError, ValueError):
            return _err(f"cannot import message type {type_name!r}")
        received = [0]

        def on_message(msg) -> None:
            received[0] += 1
            print(f"--- {topic} #{received[0]} ({type_name})")
            print("\n".join(format_message(msg, max_items=args.max_items)), flush=True)

        qos = _subscriber_qos(node, topic) if found else QoSProfile(depth=10)
        node.create_subscription(msg_type, topic, on_message, qos)
        try:
            done = spin_until(executor, lambda: count > 0 and received[0] >= count, args.timeout)
        except KeyboardInterrupt:
            return 0
        except BrokenPipeError:  # `rvt-ros echo ... | head`: the reader has gone, which is fine
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        if not done and count > 0:
            return _err(f"{topic}: {received[0]} of {count} message(s) within {args.timeout:g} s")
    return 0


# -------------------------------------------------------------------------------------------- param
def coerce_parameter(name: str, text: str, current_type: int) -> Parameter:
    """VALUE text -> a Parameter of the node's current type (YAML scalar or list; an int where the
    node has a double becomes a float, anything where it has a string stays the text).
    Raises ValueError with a clear reason when the text does not fit that type."""
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        value = text
    kind = Parameter.Type(current_type)
    if kind == Parameter.Type.NOT_SET:  # not declared (or undeclared-allowed node): infer from YAML
        try:
            kind = Parameter.Type.from_parameter_value(value)
        except TypeError as e:
            raise ValueError(f"{name}: cannot make a parameter of {text!r}: {e}") from None
    elif kind == Parameter.Type.STRING and not isinstance(value, str):
        value = text
    elif kind == Parameter.Type.STRING_ARRAY and isinstance(value, list):
        value = [str(v) for v in value]
    elif kind == Parameter.Type.DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    elif kind == Parameter.Type.DOUBLE_ARRAY and isinstance(value, list):
        value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    try:
        return Parameter(name, kind, value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} is a {kind.name.lower()} parameter; {text!r} is not one") from None


def param(argv: list[str]) -> int:
    """Get (NODE NAME) or set (NODE NAME VALUE) a parameter through the node's standard services."""
    parser = argparse.ArgumentParser(
        prog="rvt-ros param",
        description="Get or set a node parameter through its standard parameter services.",
        epilog="example: rvt-ros param sim_node task stack_blocks",
    )
    parser.add_argument("node", help="node name, e.g. sim_node or /ns/sim_node")
    parser.add_argument("name", help="parameter name")
    parser.add_argument("value", nargs="?", help="new value, parsed as YAML into the parameter's type (omit to get)")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the node (default 10)")
    args = parser.parse_args(argv)
    fqn = args.node if args.node.startswith("/") else "/" + args.node
    with ros_client("param") as (node, executor):
        got = _call(node, executor, GetParameters, f"{fqn}/get_parameters", GetParameters.Request(names=[args.name]), args.timeout, RESEND_S)
        if got is None:
            return 1
        current = got.values[0] if got.values else None
        current_type = current.type if current is not None else ParameterType.PARAMETER_NOT_SET
        if args.value is None:
            if current_type == ParameterType.PARAMETER_NOT_SET:
                return _err(f"{fqn} has no parameter {args.name!r}")
            print(f"{fqn} {args.name} = {parameter_value_to_python(current)!r} ({Parameter.Type(current_type).name.lower()})")
            return 0
        try:
            new = coerce_parameter(args.name, args.value, current_type)
        except ValueError as e:
            return _err(f"{fqn}: {e}")
        answer = _call(
            node, executor, SetParameters, f"{fqn}/set_parameters",
            SetParameters.Request(parameters=[new.to_parameter_msg()]), args.timeout, RESEND_S,
        )  # fmt: skip
        if answer is None:
            return 1
        result = answer.results[0]
        if not result.successful:
            return _err(f"{fqn} refused {args.name} = {new.value!r}: {result.reason or 'no reason given'}")
        print(f"{fqn} {args.name} = {new.value!r} ({new.type_.name.lower()})")
    return 0


# -------------------------------------------------------------------------------------------- reset
def reset(argv: list[str]) -> int:
    """Call /sim/reset (std_srvs/Trigger) and print the answer."""
    parser = argparse.ArgumentParser(
        prog="rvt-ros reset",
        description="Rebuild the sim scene for sim_node's current task, variation and seed (set them with `rvt-ros param`).",
    )
    parser.add_argument("--service", default=topic_names.SIM_RESET, help=f"service (default {topic_names.SIM_RESET})")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the answer (default 30)")
    args = parser.parse_args(argv)
    with ros_client("reset") as (node, executor):
        answer = _call(node, executor, Trigger, args.service, Trigger.Request(), args.timeout)
        if answer is None:
            return 1
        print(f"{args.service}: {'ok' if answer.success else 'FAILED'}{': ' + answer.message if answer.message else ''}")
        return 0 if answer.success else 1

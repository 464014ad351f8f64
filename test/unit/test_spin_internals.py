"""The rclpy internals :mod:`msv_ros.spin`'s lean loop is built on. A new rclpy that renames or drops one of them
fails here, naming it, instead of deep inside a launched graph (``MSV_SPIN=executor`` is the way around it until
the spinner is adapted)."""

from __future__ import annotations

from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from std_msgs.msg import Int32

from msv_ros import qos


def _missing(obj: Any, names: tuple[str, ...]) -> list[str]:
    return [n for n in names if not hasattr(obj, n)]


def test_the_rclpy_internals_of_the_lean_spinner_exist(rclpy_context: Any) -> None:
    node = Node("internals", context=rclpy_context)
    try:
        pub = node.create_publisher(Int32, "x", qos.COMMAND)
        sub = node.create_subscription(Int32, "x", lambda _m: None, qos.COMMAND)
        timer = node.create_timer(10.0, lambda: None)
        problems = []
        problems += [f"_rclpy.{n}" for n in _missing(_rclpy, ("WaitSet", "RCLError"))]
        problems += [f"Subscription.{n}" for n in _missing(sub, ("handle", "callback", "msg_type", "raw",
                                                                  "topic_name", "_callback_type", "CallbackType"))]
        problems += [f"Subscription.handle.{n}" for n in _missing(sub.handle, ("pointer", "take_message"))]
        problems += [f"Timer.{n}" for n in _missing(timer, ("handle", "callback"))]
        problems += [f"Timer.handle.{n}" for n in _missing(timer.handle, ("pointer", "call_timer"))]
        problems += [f"Context.{n}" for n in _missing(rclpy_context, ("handle", "ok"))]
        problems += [f"Node.{n}" for n in _missing(node, ("subscriptions", "timers"))]
        assert not problems, f"rclpy internals msv_ros.spin uses are gone: {', '.join(problems)}"
        assert hasattr(sub.CallbackType, "MessageOnly"), "Subscription.CallbackType.MessageOnly is gone"
        # the wait set's calls, as LeanSpinner makes them: one subscription and one timer, ready entities by
        # pointer, take_message(type, raw) -> (message, info)
        with sub.handle, timer.handle, rclpy_context.handle:
            ws = _rclpy.WaitSet(1, 0, 1, 0, 0, 0, rclpy_context.handle)
            pub.publish(Int32(data=7))
            taken = None
            for _ in range(100):
                ws.clear_entities()
                ws.add_subscription(sub.handle)
                ws.add_timer(timer.handle)
                ws.wait(int(0.05 * 1e9))
                if sub.handle.pointer in set(ws.get_ready_entities("subscription")):
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    break
            assert taken is not None, "the wait set never reported the subscription ready"
            assert taken[0].data == 7
            assert set(ws.get_ready_entities("timer")) <= {timer.handle.pointer}
    finally:
        node.destroy_node()

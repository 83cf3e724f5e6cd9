"""Subscriptions that take their whole backlog per wake-up, for recording kHz streams in Python.

An rclpy executor spends far more per message (rebuilding its wait set) than a recorder spends
writing one: at a few kHz it falls behind and the DDS history overflows. A `DrainingCallback`
handles the message the executor hands over, then takes what else is queued on the same
subscription directly, as `rclpy.wait_for_message` does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

__all__ = ["DrainingCallback", "subscribe_draining", "drain", "receive_time"]

MAX_BATCH = 1000  # messages taken per wake-up, so one busy topic cannot starve the others

Handler = Callable[[Any, dict[str, Any]], None]


def receive_time(info: dict[str, Any]) -> int:
    """DDS receive time [ns, system clock] of a message, or now if the middleware gives none."""
    stamp = info.get("received_timestamp")
    return int(stamp) if stamp else time.time_ns()


class DrainingCallback:
    def __init__(self, handler: Handler) -> None:
        self.handler = handler
        self.subscription: Subscription | None = None

    def __call__(self, msg: Any, info: dict[str, Any]) -> None:
        self.handler(msg, info)
        sub = self.subscription
        if sub is None:
            return
        with sub.handle:
            for _ in range(MAX_BATCH):
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                self.handler(*taken)


def subscribe_draining(node: Node, msg_type: Any, topic: str, handler: Handler, qos: QoSProfile, *,
                       raw: bool = False, callback_group: CallbackGroup | None = None) -> Subscription:
    """`node.create_subscription` whose `handler(msg, info)` also gets the queued backlog.

    With `callback_group=HOT_PATH` no executor runs it: the caller's loop calls `drain(sub)`.
    """
    callback = DrainingCallback(handler)
    sub: Subscription = node.create_subscription(msg_type, topic, callback, qos, raw=raw,  # type: ignore[arg-type]
                                                 callback_group=callback_group)
    callback.subscription = sub
    return sub


def drain(sub: Subscription) -> int:
    """Hand what is queued on a `subscribe_draining` subscription to its handler (at most MAX_BATCH); the count."""
    callback = sub.callback
    assert isinstance(callback, DrainingCallback)
    n = 0
    with sub.handle:
        for n in range(1, MAX_BATCH + 1):  # noqa: B007  # n is the count taken
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return n - 1
            callback.handler(*taken)
    return n

"""The loop's hot path: a reused wait set and a direct take, the node's other entities on a side thread.

A node in the control loop (simulator, controller, bridge) spends most of a sample in the generic
rclpy executor, which rebuilds its wait set from every entity of the node on each wake-up. Here:

- the loop's own subscription is created in `HOT_PATH` (a callback group no executor runs), and
  the loop thread waits on it with one `Waiter`: a wait set built once, refilled per wait with the
  same few handles, then `take` straight from the subscription;
- everything else (services, parameter services, timers, low-rate subscriptions) runs on a
  `SideExecutor` in a second thread, optionally under a lock the loop thread also takes, so no
  callback needs its own locking. It sleeps in rcl_wait with the GIL released, so it costs the loop
  nothing between its (rare) callbacks.

Measured on this machine (bench/bench_ros.py, ping-pong between two processes): the reused wait
set does 2.5 to 3x the round trips of `SingleThreadedExecutor.spin_once`, and a second thread with
an idle executor (a service, a 1 Hz timer) leaves it unchanged.

Jazzy's rclpy has no public wait-set class; `Waiter` uses the one rclpy's own public
`rclpy.wait_for_message` and every `Waitable.add_to_wait_set` use, from one place here, so a later
rclpy changes one module. Callback groups, guard conditions, executors and `Subscription.handle`
are public rclpy API.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, ShutdownException, SingleThreadedExecutor, TimeoutException
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition
from rclpy.subscription import Subscription

from ftsm_crane_control.nodes.ros_params import STOP_POLL, stop_requested

__all__ = ["HotPathGroup", "HOT_PATH", "Waiter", "SideExecutor", "LoopStopped"]

STOP_POLL_NS = int(STOP_POLL * 1e9)  # longest wait before a SIGINT/SIGTERM seen by run_node is noticed


class LoopStopped(Exception):
    """The context was shut down, the waiter was stopped, or Ctrl-C arrived while waiting."""


class HotPathGroup(CallbackGroup):
    """Callback group of the entities the loop thread serves itself: no executor waits on or runs them."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


HOT_PATH = HotPathGroup()


class Waiter:
    """One wait set over `subscriptions`, a wake-up guard condition and the Ctrl-C guard, built once."""

    def __init__(self, context: Context, subscriptions: Sequence[Subscription]) -> None:
        self._context = context
        self._subs = list(subscriptions)
        self._handles = [s.handle for s in self._subs]
        self._wake = GuardCondition(None, HOT_PATH, context=context)
        self._sigint = SignalHandlerGuardCondition(context=context)
        self._stopped = False
        handle = context.handle
        if handle is None:
            raise ValueError("the context is not initialised: call rclpy.init first")
        with handle:
            self._ws = _rclpy.WaitSet(len(self._subs), 2, 0, 0, 0, 0, handle)
        context.on_shutdown(self.stop)

    def wait(self, timeout_ns: int) -> None:
        """Block until a subscription may have data, `wake`, Ctrl-C or `timeout_ns` (< 0: no timeout).

        Raises LoopStopped after `stop` or when the context is shut down; a pending Ctrl-C is raised
        as KeyboardInterrupt by Python once this returns.
        """
        if self.stopped or not self._context.ok():
            raise LoopStopped
        # run_node's signal handler only sets a flag (ros_params.stop_requested), seen when this returns.
        timeout_ns = STOP_POLL_NS if timeout_ns < 0 else min(timeout_ns, STOP_POLL_NS)
        ws = self._ws
        with ExitStack() as stack:
            for h in self._handles:
                stack.enter_context(h)
            stack.enter_context(self._wake.handle)
            stack.enter_context(self._sigint.handle)
            ws.clear_entities()
            for h in self._handles:
                ws.add_subscription(h)
            ws.add_guard_condition(self._wake.handle)
            ws.add_guard_condition(self._sigint.handle)
            ws.wait(timeout_ns)
        if self.stopped or not self._context.ok():
            raise LoopStopped

    @staticmethod
    def take(sub: Subscription) -> tuple[Any, dict[str, Any]] | None:
        """The next queued message of `sub` and its info (receive times), or None when none is queued."""
        with sub.handle:
            taken: tuple[Any, dict[str, Any]] | None = sub.handle.take_message(sub.msg_type, sub.raw)
        return taken

    def wake(self) -> None:
        """Make a current or the next `wait` return (thread-safe)."""
        try:
            self._wake.trigger()
        except Exception:  # noqa: BLE001  # destroyed at shutdown: nothing left to wake
            pass

    def stop(self) -> None:
        """Every later `wait` raises LoopStopped."""
        self._stopped = True
        self.wake()

    @property
    def stopped(self) -> bool:
        return self._stopped or stop_requested()

    def close(self) -> None:
        self.stop()
        self._ws.destroy_when_not_in_use()
        self._sigint.destroy()
        self._wake.destroy()


class _LockedExecutor(SingleThreadedExecutor):
    """A single-threaded executor that runs each callback holding `lock` (waiting is done without it)."""

    def __init__(self, lock: threading.RLock | None, context: Context) -> None:
        super().__init__(context=context)
        self._lock = lock

    def spin_once(self, timeout_sec: float | None = None) -> None:
        try:
            handler = self.wait_for_ready_callbacks(timeout_sec=timeout_sec)[0]
        except TimeoutException:
            return
        if self._lock is None:
            handler()
        else:
            with self._lock:
                handler()
        exc = handler.exception()
        if exc is not None:
            raise exc


class SideExecutor:
    """The node's entities outside HOT_PATH (services, parameters, timers, ...) on a daemon thread.

    With `lock`, each callback runs holding it; the loop thread takes the same lock around its own
    work, so the two never interleave. An exception from a callback ends the thread and is raised
    again by `check` (the loop calls it after each wait).
    """

    def __init__(self, node: Node, *, lock: threading.RLock | None = None, waiter: Waiter | None = None) -> None:
        self._executor = _LockedExecutor(lock, node.context)
        self._executor.add_node(node)
        self._waiter = waiter
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._spin, name=f"{node.get_name()}_side", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except (ExternalShutdownException, ShutdownException):
            pass
        except BaseException as exc:  # noqa: BLE001  # handed to the loop thread by check()
            self._error = exc
            if self._waiter is not None:
                self._waiter.wake()

    def check(self) -> None:
        """Raise the exception that ended the side thread, if any."""
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def stop(self, timeout: float = 2.0) -> None:
        self._executor.shutdown(timeout_sec=timeout)
        if self._thread.is_alive():
            self._thread.join(timeout)

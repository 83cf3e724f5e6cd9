"""The hot path with real rclpy in this process: reused wait set, direct take, side executor, stopping."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from ftsm_crane_control.nodes.hot_path import HOT_PATH, LoopStopped, SideExecutor, Waiter

pytestmark = [pytest.mark.ros]


def _domain() -> int:
    lo, hi = (int(v) for v in os.environ.get("FTSM_TEST_DOMAINS", "1-101").split("-"))
    return lo + os.getpid() % (hi - lo + 1)


@pytest.fixture
def node() -> Iterator[Node]:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=_domain())
    n = rclpy.create_node("hot_path_test", context=ctx)
    yield n
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _until(cond: Callable[[], bool], timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "condition not reached"
        time.sleep(0.005)


def test_waiter_takes_every_message_in_order_and_no_executor_runs_the_callback(node: Node) -> None:
    called: list[float] = []
    sub = node.create_subscription(Float64, "hot", lambda m: called.append(m.data), 100, callback_group=HOT_PATH)
    pub = node.create_publisher(Float64, "hot", 100)
    _until(lambda: pub.get_subscription_count() == 1)
    waiter = Waiter(node.context, [sub])
    for i in range(5):
        pub.publish(Float64(data=float(i)))
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    executor.spin_once(timeout_sec=0.2)  # the executor does not even wait on HOT_PATH entities
    got: list[float] = []
    end = time.monotonic() + 10.0
    while len(got) < 5 and time.monotonic() < end:
        waiter.wait(100_000_000)
        while (taken := waiter.take(sub)) is not None:
            got.append(taken[0].data)
            assert "received_timestamp" in taken[1]
    assert got == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert called == []
    assert waiter.take(sub) is None
    t0 = time.monotonic()
    waiter.wait(20_000_000)  # nothing queued: returns at the timeout
    assert time.monotonic() - t0 >= 0.019
    executor.shutdown()
    waiter.close()


def test_stop_and_shutdown_end_the_wait(node: Node) -> None:
    sub = node.create_subscription(Float64, "hot", lambda m: None, 1, callback_group=HOT_PATH)
    waiter = Waiter(node.context, [sub])
    threading.Timer(0.05, waiter.stop).start()
    with pytest.raises(LoopStopped):
        waiter.wait(-1)  # woken from another thread, no timeout
    other = Waiter(node.context, [sub])
    threading.Timer(0.05, node.context.shutdown).start()
    with pytest.raises(LoopStopped):
        other.wait(-1)


def test_side_executor_serves_services_under_the_loops_lock(node: Node) -> None:
    lock = threading.RLock()
    served: list[str] = []

    def on_trigger(req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        served.append("in")
        resp.success = True
        return resp

    node.create_service(Trigger, "~/poke", on_trigger)
    side = SideExecutor(node, lock=lock)
    side.start()
    ctx = node.context
    caller = rclpy.create_node("hot_path_caller", context=ctx)
    client = caller.create_client(Trigger, "/hot_path_test/poke")
    assert client.wait_for_service(timeout_sec=10.0)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(caller)
    with lock:  # the loop thread is inside a sample: the callback must wait for it
        future = client.call_async(Trigger.Request())
        executor.spin_once(timeout_sec=0.3)
        assert served == []
    executor.spin_until_future_complete(future, timeout_sec=10.0)
    assert future.done() and future.result() is not None and future.result().success
    assert served == ["in"]
    side.check()
    executor.shutdown()
    caller.destroy_node()
    side.stop()


def test_an_exception_in_a_side_callback_reaches_the_loop(node: Node) -> None:
    def boom() -> None:
        raise RuntimeError("side callback failed")

    sub = node.create_subscription(Float64, "hot", lambda m: None, 1, callback_group=HOT_PATH)
    waiter = Waiter(node.context, [sub])
    node.create_timer(0.01, boom)
    side = SideExecutor(node, waiter=waiter)
    side.start()
    waiter.wait(10_000_000_000)  # woken by the failure, long before the timeout
    with pytest.raises(RuntimeError, match="side callback failed"):
        side.check()
    side.stop()
    waiter.close()

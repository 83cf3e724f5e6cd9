"""Recorder throughput over DDS: crane_recorder against a plain executor-callback recorder (baseline).

Not a test: prints figures measured in this run on this machine. Both readers run in their own
process, subscribe raw to joint_states (reliable, keep-last 1000) and write the same MCAP bag:
- baseline: one rclpy executor callback per message (what a straightforward node does);
- crane_recorder: its RecorderNode, whose callbacks also take the queued backlog (ros_drain).
Workloads: the three 1 kHz topics of a lockstep run going 2x real time (6 kHz) for 3 s, and a
burst of 20000 messages as fast as one Python publisher goes. Goal: no loss at 6 kHz.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

READER_TIMEOUT = 20.0  # [s] a reader stops this long after its first message at the latest


def reader(kind: str, bag: str, expect: int) -> None:
    """Subprocess: receive `expect` messages (or time out) and print count and busy time as JSON."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from ftsm_crane_control.nodes.recorder_node import RecorderNode
    from ftsm_crane_control.tools.bag_writer import BagWriter

    rclpy.init(args=["reader", "--ros-args", "-p", f"bag:={bag}", "-p", "topics:=[joint_states]"])
    if kind == "drain":
        node = RecorderNode()
        count = lambda: node.messages  # noqa: E731
        close = node.close
    else:
        from rclpy.node import Node

        node = Node("baseline_recorder")
        writer = BagWriter(bag)
        writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        box = [0]

        def write(data: bytes, info: dict[str, int]) -> None:
            writer.write("/joint_states", info["received_timestamp"], data)
            box[0] += 1

        node.create_subscription(JointState, "joint_states", write, QoSProfile(depth=1000), raw=True)
        count = lambda: box[0]  # noqa: E731
        close = writer.close
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    print("ready", flush=True)
    first = last = None
    idle_since = time.monotonic()
    while True:
        before = count()
        ex.spin_once(timeout_sec=0.05)
        now = time.monotonic()
        if count() != before:
            first = first if first is not None else now
            last, idle_since = now, now
        if count() >= expect or (first is not None and now - idle_since > 2.0) or \
                (first is not None and now - first > READER_TIMEOUT):
            break
    close()
    print(json.dumps({"count": count(), "busy_s": (last or 0.0) - (first or 0.0)}), flush=True)


def publish(n: int, rate_hz: float | None) -> float:
    """Publish n JointStates once a reader is matched; returns the publishing time [s]."""
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node("bench_publisher")
    pub = node.create_publisher(JointState, "joint_states", QoSProfile(depth=n))
    end = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1:
        if time.monotonic() > end:
            raise RuntimeError("the reader did not subscribe")
        time.sleep(0.02)
    time.sleep(0.5)
    msg = JointState(name=["cart", "swing"], position=[0.0, 0.0], velocity=[0.0, 0.0])
    period = 1.0 / rate_hz if rate_hz else 0.0
    t0 = time.perf_counter()
    for k in range(n):
        msg.position[0] = k * 1e-3
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        pub.publish(msg)
        if period and (k + 1) % 6 == 0:  # sleep in small batches: a busy wait would take the reader's core
            ahead = t0 + (k + 1) * period - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
    elapsed = time.perf_counter() - t0
    time.sleep(1.0)  # let the reliable protocol repair before the publisher goes away
    node.destroy_node()
    rclpy.try_shutdown()
    return elapsed


def run(kind: str, n: int, rate_hz: float | None, tmp: Path) -> tuple[int, float, float]:
    bag = tmp / f"{kind}_{n}_{rate_hz}"
    proc = subprocess.Popen([sys.executable, __file__, "--reader", kind, str(bag), str(n)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != "ready":
        raise RuntimeError(f"{kind} reader did not start")
    code = subprocess.run([sys.executable, __file__, "--publish", str(n), str(rate_hz or 0.0)],
                          capture_output=True, text=True, timeout=120)
    if code.returncode != 0:
        raise RuntimeError(code.stderr)
    pub_s = float(code.stdout.strip())
    out, _ = proc.communicate(timeout=60)
    result = json.loads(out.strip().splitlines()[-1])
    return int(result["count"]), float(result["busy_s"]), pub_s


def main() -> None:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", "79")
    cases = [("3 topics x 1 kHz at 2x real time", 18000, 6000.0), ("burst, as fast as possible", 20000, None)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, n, rate in cases:
            results = {kind: run(kind, n, rate, Path(tmp)) for kind in ("naive", "drain")}
            rows.append((label, n, results))
    print(f"{'workload':34s} {'reader':16s} {'recorded':>10s} {'lost':>7s} {'rate':>11s} {'published at':>13s}")
    for label, n, results in rows:
        for kind, (count, busy, pub_s) in results.items():
            name = "baseline" if kind == "naive" else "crane_recorder"
            rate = f"{count / busy:,.0f}/s" if busy > 0 else "-"
            print(f"{label:34s} {name:16s} {count:>10d} {100 * (1 - count / n):>6.1f}% {rate:>11s} "
                  f"{n / pub_s:>11,.0f}/s")
        (bc, bb, _), (dc, db, _) = results["naive"], results["drain"]
        if bb > 0 and db > 0:
            print(f"{'':34s} {'ratio':16s} {dc / max(bc, 1):>9.2f}x {'':7s} {(dc / db) / (bc / bb):>10.1f}x")
    print("goal: no loss at 6 kHz (a lockstep run at twice real time)")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--reader":
        reader(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    elif len(sys.argv) > 1 and sys.argv[1] == "--publish":
        print(publish(int(sys.argv[2]), float(sys.argv[3]) or None))
    else:
        main()

"""Bus latency: pose -> echo service (another process) -> mode command, over Zenoh through the router.

    python -m bench.bus [--n 2000] [--burst 5000]

Each round trip encodes a Pose, publishes it on ``mimic/<robot>/mocap/pose``; the echo process decodes it and
publishes a ModeCommand on ``cmd/mode``, which this process decodes. Reported: median and p99 round-trip
latency (target p99 <= 5 ms), and messages/s when poses are sent back to back (each answered by one command).
Baselines in the same run: the same round trip over a plain loopback TCP socket pair to an echo process, and
the msgpack encode + decode cost of one Pose and one ModeCommand alone.
"""

from __future__ import annotations

import argparse
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np

from services.launcher import free_port
from shared import keys, messages

ROBOT = "bench"
EPISODE = "bench-1"


def pose(seq: int) -> messages.Pose:
    return messages.Pose(robot=ROBOT, episode=EPISODE, seq=seq, stamp=time.time(), x=0.1 * seq, y=0.2, theta=0.3,
                         measured_seq=seq, height="high", mode=1, source="policy")


def command(pose_seq: int) -> messages.ModeCommand:
    return messages.ModeCommand(robot=ROBOT, episode=EPISODE, pose_seq=pose_seq, seq=pose_seq, stamp=time.time(),
                                mode=1, source="policy")


def answer(data: bytes) -> bytes:
    """What the echo does: decode the pose, encode the command answering it."""
    return messages.encode(command(messages.decode(data, messages.Pose).seq))


# ------------------------------------------------------------------------------------------ echo processes


def echo_zenoh(endpoint: str) -> None:
    import zenoh

    from services.zenoh_util import client_config

    with zenoh.open(client_config([endpoint])) as session:
        publisher = session.declare_publisher(keys.cmd_key(ROBOT), congestion_control=zenoh.CongestionControl.BLOCK)
        subscriber = session.declare_subscriber(
            keys.pose_key(ROBOT), lambda sample: publisher.put(answer(sample.payload.to_bytes()))
        )
        token = session.liveliness().declare_token(keys.alive_key(ROBOT, "echo"))
        sys.stdin.read()  # run until the parent closes our stdin
        token.undeclare()
        subscriber.undeclare()


def read_frame(stream: socket.socket) -> bytes:
    header = stream.recv(4, socket.MSG_WAITALL)
    if len(header) < 4:
        raise EOFError
    (length,) = struct.unpack("<I", header)
    return stream.recv(length, socket.MSG_WAITALL)


def frame(data: bytes) -> bytes:
    return struct.pack("<I", len(data)) + data


def echo_tcp(port: int) -> None:
    with socket.create_connection(("127.0.0.1", port)) as stream:
        stream.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            while True:
                stream.sendall(frame(answer(read_frame(stream))))
        except (EOFError, ConnectionError):
            pass


# ------------------------------------------------------------------------------------------ measurements


def spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bench.bus", *args], stdin=subprocess.PIPE)


def zenoh_round_trips(n: int, burst: int) -> tuple[np.ndarray, float]:
    import zenoh

    from services.launcher import alive_services
    from services.zenoh_util import client_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--zenoh-listen", endpoint, "--robot", ROBOT],
                              stderr=subprocess.DEVNULL)
    echo = spawn("--echo-zenoh", endpoint)
    try:
        with zenoh.open(client_config([endpoint], wait_seconds=30)) as session:
            while "echo" not in alive_services(session, ROBOT):
                time.sleep(0.05)
            replies = session.declare_subscriber(keys.cmd_key(ROBOT), zenoh.handlers.FifoChannel(burst + 16))
            publisher = session.declare_publisher(
                keys.pose_key(ROBOT), congestion_control=zenoh.CongestionControl.BLOCK
            )
            time.sleep(0.3)
            latencies = []
            for seq in range(n + 100):  # the first 100 warm up
                start = time.perf_counter()
                publisher.put(messages.encode(pose(seq)))
                reply = messages.decode(replies.recv().payload.to_bytes(), messages.ModeCommand)
                elapsed = time.perf_counter() - start
                assert reply.pose_seq == seq, (reply.pose_seq, seq)
                if seq >= 100:
                    latencies.append(elapsed)
            start = time.perf_counter()
            sender = threading.Thread(target=lambda: [publisher.put(messages.encode(pose(s))) for s in range(burst)])
            sender.start()
            for _ in range(burst):
                messages.decode(replies.recv().payload.to_bytes(), messages.ModeCommand)
            rate = burst / (time.perf_counter() - start)
            sender.join()
    finally:
        echo.stdin.close()
        echo.wait(10)
        router.terminate()
        router.wait(10)
    return np.array(latencies), rate


def tcp_round_trips(n: int) -> np.ndarray:
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        echo = spawn("--echo-tcp", str(server.getsockname()[1]))
        stream, _ = server.accept()
    with stream:
        stream.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        latencies = []
        for seq in range(n + 100):
            start = time.perf_counter()
            stream.sendall(frame(messages.encode(pose(seq))))
            reply = messages.decode(read_frame(stream), messages.ModeCommand)
            elapsed = time.perf_counter() - start
            assert reply.pose_seq == seq
            if seq >= 100:
                latencies.append(elapsed)
    echo.wait(10)
    return np.array(latencies)


def codec_cost(n: int) -> float:
    """Seconds per Pose encode+decode plus ModeCommand encode+decode (the codec work of one round trip)."""
    start = time.perf_counter()
    for seq in range(n):
        messages.decode(messages.encode(pose(seq)), messages.Pose)
        messages.decode(messages.encode(command(seq)), messages.ModeCommand)
    return (time.perf_counter() - start) / n


def ms(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q) * 1e3)


def main(n: int, burst: int) -> None:
    zenoh_latency, rate = zenoh_round_trips(n, burst)
    tcp_latency = tcp_round_trips(n)
    codec = codec_cost(n)
    print(f"bench.bus  n={n} round trips, burst={burst}")
    print(f"  zenoh  pose->echo->mode (via router): median {ms(zenoh_latency, 50):.3f} ms  "
          f"p99 {ms(zenoh_latency, 99):.3f} ms  max {ms(zenoh_latency, 100):.3f} ms   target p99 <= 5 ms: "
          f"{'PASS' if ms(zenoh_latency, 99) <= 5.0 else 'FAIL'}")
    print(f"  zenoh  back-to-back throughput: {rate:,.0f} round trips/s")
    print(f"  baseline  plain TCP socket pair, same codec: median {ms(tcp_latency, 50):.3f} ms  "
          f"p99 {ms(tcp_latency, 99):.3f} ms")
    print(f"  baseline  msgpack codec alone (encode+decode Pose and ModeCommand): {codec * 1e6:.1f} us")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m bench.bus", description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="timed round trips (after 100 warm-up ones)")
    parser.add_argument("--burst", type=int, default=5000, help="poses sent back to back for the throughput")
    parser.add_argument("--echo-zenoh", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--echo-tcp", metavar="PORT", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo_zenoh:
        echo_zenoh(args.echo_zenoh)
    elif args.echo_tcp:
        echo_tcp(args.echo_tcp)
    else:
        main(args.n, args.burst)

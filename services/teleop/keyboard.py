"""Drive a robot from a terminal: one key press, one gait step.

    w / up arrow     straight        a / left arrow   turn left (F)     d / right arrow  turn right (R)
    h                high gait       l                low gait          space            call for help (-1)
    r                reset the episode on the course                    q / Ctrl-C       quit

Each step key answers the robot's latest pose of its running episode (the plant executes one command per pose,
so keys pressed before the step's pose arrives are ignored by it). The terminal is put in raw mode (termios/tty,
no extra dependency) and restored on exit.
"""

from __future__ import annotations

import select
import sys
import termios
import threading
import time
import tty

import zenoh

from services.zenoh_util import message_publisher
from shared import gait, keys, messages
from shared.episodes import EpisodeTracker

_TURN_KEYS = {"w": 0, "\x1b[A": 0, "a": 1, "\x1b[D": 1, "d": -1, "\x1b[C": -1}


def read_key(timeout: float) -> str | None:
    """One key (an arrow key is its 3-byte escape sequence) or ``None`` after ``timeout`` seconds."""
    ready, _, _ = select.select([sys.stdin], [], [], timeout)
    if not ready:
        return None
    key = sys.stdin.read(1)
    if key == "\x1b":
        key += sys.stdin.read(2)
    return key


class LatestPose:
    """The robot's latest pose of its running episode, kept up to date by Zenoh callbacks (malformed samples are
    skipped: they only come from a misbehaving client)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tracker = EpisodeTracker()
        self.pose: messages.Pose | None = None

    def on_sample(self, sample: zenoh.Sample) -> None:
        message_type = messages.Pose if str(sample.key_expr).endswith("/mocap/pose") else messages.Event
        try:
            message = messages.decode(sample.payload.to_bytes(), message_type)
        except messages.MessageError:
            return
        with self._lock:
            if message_type is messages.Event:
                self._tracker.on_event(message)
            elif self._tracker.is_current(message.episode):
                self._tracker.observe(message)
                self.pose = message

    def due(self) -> messages.Pose | None:
        with self._lock:
            return self.pose if self._tracker.running and self.pose is not None else None


def main(conf: zenoh.Config, robot: str, course: str, stop: threading.Event) -> None:
    """Read keys and publish one ModeCommand (source=operator) per step key until q or ``stop``."""
    height, seq = "high", 0
    latest = LatestPose()
    saved = termios.tcgetattr(sys.stdin)
    with zenoh.open(conf) as session:
        cmd_pub = message_publisher(session, keys.cmd_key(robot), messages.ModeCommand)
        subscriber = session.declare_subscriber(f"{keys.ROOT}/{robot}/**", latest.on_sample)
        token = session.liveliness().declare_token(keys.alive_key(robot, "teleop"))
        print(__doc__.split("\n\n")[1], end="\r\n")
        try:
            tty.setraw(sys.stdin)
            while not stop.is_set():
                key = read_key(0.2)
                if key is None:
                    continue
                if key in ("q", "\x03"):
                    break
                if key in ("h", "l"):
                    height = "high" if key == "h" else "low"
                    print(f"height: {height}", end="\r\n")
                    continue
                if key == "r":
                    request = messages.encode(messages.ResetRequest(course=course))
                    for reply in session.get(keys.reset_key(robot), payload=request, timeout=5.0):
                        if reply.ok is not None:
                            pose = messages.decode(reply.ok.payload.to_bytes(), messages.ResetReply).pose
                            print(f"reset: x={pose.x:.2f} y={pose.y:.2f} θ={pose.theta:.2f}", end="\r\n")
                        else:
                            print(f"reset failed: {reply.err.payload.to_bytes().decode(errors='replace')}", end="\r\n")
                    continue
                if key == " ":
                    mode = gait.HELP
                elif key in _TURN_KEYS:
                    mode = gait.walk_mode(height, _TURN_KEYS[key])
                else:
                    continue
                pose = latest.due()
                if pose is None:
                    print("no episode running: press r to reset", end="\r\n")
                    continue
                seq += 1
                command = messages.ModeCommand(robot=robot, episode=pose.episode, pose_seq=pose.seq, seq=seq,
                                               stamp=time.time(), mode=mode, source=messages.CommandSource.OPERATOR)
                cmd_pub.put(messages.encode(command))
                print(f"sent {gait.mode_name(mode)} at pose {pose.seq}", end="\r\n")
        finally:
            termios.tcsetattr(sys.stdin, termios.TCSADRAIN, saved)
            token.undeclare()
            subscriber.undeclare()
            cmd_pub.undeclare()

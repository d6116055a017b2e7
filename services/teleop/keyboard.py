"""Drive a robot from a terminal: one key press, one gait step.

    w / up arrow     straight        a / left arrow   turn left (F)     d / right arrow  turn right (R)
    h                high gait       l                low gait          space            call for help (-1)
    r                reset the episode on the course                    q / Ctrl-C       quit

The terminal is put in raw mode (termios/tty, no extra dependency) and restored on exit.
"""

from __future__ import annotations

import select
import sys
import termios
import threading
import time
import tty

import zenoh

from shared import gait, keys, messages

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


def main(conf: zenoh.Config, robot: str, course: str, stop: threading.Event) -> None:
    """Read keys and publish one ModeCommand (source=teleop) per step key until q or ``stop``."""
    height, seq = "high", 0
    saved = termios.tcgetattr(sys.stdin)
    with zenoh.open(conf) as session:
        cmd_pub = session.declare_publisher(keys.cmd_key(robot), encoding=messages.encoding_of(messages.ModeCommand))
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
                seq += 1
                cmd_pub.put(messages.encode(messages.ModeCommand(robot, seq, time.time(), mode, "teleop")))
                print(f"sent {gait.mode_name(mode)}", end="\r\n")
        finally:
            termios.tcsetattr(sys.stdin, termios.TCSADRAIN, saved)
            token.undeclare()
            cmd_pub.undeclare()

"""The episode protocol from the side of a service that follows a robot: which episode runs, which poses to answer.

    from shared.episodes import EpisodeTracker
    tracker = EpisodeTracker()
    if tracker.on_event(event):            # an Episode when the event is a reset
        first = tracker.release_held()     # its first pose, if that overtook the reset event
    if tracker.on_pose(pose):              # a pose of the running episode, not answered yet
        command = ModeCommand(..., episode=pose.episode, pose_seq=pose.seq, ...)
        tracker.sent(command)
    again = tracker.lost_command(event)    # the plant's watchdog still waits at the pose that command answered
    tracker.observe(pose)                  # a follower that answers nothing (the logger) still shows it its poses

The plant (services/plant) names every episode with an id no earlier episode and no other plant process can
have, stamps each pose and event with it and numbers the poses within the episode; a command names the episode
and the pose it answers, and the plant executes only the one answering its current pose. So a follower needs
no clock and no settle time: a pose of the running episode that was not answered yet is answered once; anything
naming another episode is not. A pose may overtake its episode's ``reset`` event (they come from two
publishers): the latest pose of an episode not yet announced is held and released by that episode's reset. A pose
may also come after the next episode's reset: a pose of an episode that has ended is stale and dropped.
Only the plant's reset event starts an episode, so a pose with a made-up episode id or seq can occupy at most the
one held slot and changes nothing for later episodes.

A pose is answered once, but an answer can be lost (a router that dies with it in flight): the plant then stands
at that pose and its ``watchdog`` event, repeated while it waits, names the pose. The follower sends the same
command again (same ``seq``: one decision, delivered twice); the plant executes whichever copy arrives first
and ignores the other.

An outcome (goal, collision, help, timeout) ends the episode only when it names the pose the episode ended at:
the plant's outcome event carries the final pose's seq as ``pose_seq``, and the tracker accepts it when that is
the seq of the latest pose it saw of the episode. Poses and events come from two publishers, so the outcome may
arrive just before its final pose: an outcome naming a pose ahead of the latest is held until that pose comes
(the plant re-publishes its final pose, so a lost copy only delays it). Anything else (no ``pose_seq``, a pose
already behind, a held outcome whose pose never came) is counted in ``dropped`` and ends nothing: an outcome
made up without the episode's poses (issue #31: a goal with a seq of 1000 after 3 steps) cannot cut a recording
short. An outcome that does name the latest pose must still come from the robot's own plant login (the router's
access control gives each robot's plant its own, for its own keys only: services/security/roles.py) and name the
running episode, whose id holds the plant's instance token: that is all the plant identity a message carries.

The tracker is pure state (no clock, no I/O); teleop, policy and logger each keep one per robot.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

from shared import messages


@dataclass(frozen=True)
class Episode:
    """One episode as its ``reset`` event announced it."""

    robot: str
    id: str
    course: str
    seed: int | None
    detail: dict[str, Any]

    @classmethod
    def from_reset(cls, event: messages.Event) -> Episode:
        seed = event.detail.get("seed")
        return cls(
            robot=event.robot,
            id=event.episode,
            course=str(event.detail.get("course", "")),
            seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else None,
            detail=dict(event.detail),
        )


#: how many ended episodes a tracker remembers, to tell a late pose of one from a pose of an episode to come
PAST_EPISODES_KEPT = 16


class EpisodeTracker:
    """The episodes of one robot: the current one, whether it is running, the last pose answered in it."""

    def __init__(self) -> None:
        self.current: Episode | None = None
        self.running = False
        self.outcome: messages.Event | None = None
        self._answered: int | None = None
        self._sent: messages.ModeCommand | None = None
        self._held: messages.Pose | None = None
        #: the seq of the latest pose of the current episode seen, and an outcome waiting for the pose it names
        self._last_seq: int | None = None
        self._held_outcome: messages.Event | None = None
        #: outcomes that ended nothing, by reason (see the module docstring)
        self.dropped: Counter[str] = Counter()
        #: the ids of the episodes that ran before the current one, newest last (a late pose of one is stale)
        self._past: deque[str] = deque(maxlen=PAST_EPISODES_KEPT)

    def on_event(self, event: messages.Event) -> Episode | None:
        """Follow a plant event; returns the new ``Episode`` when ``event`` is a reset."""
        if event.kind == "reset":
            if self.current is not None:
                self._past.append(self.current.id)
            self._drop_held_outcome()
            self.current = Episode.from_reset(event)
            self.running, self.outcome, self._answered, self._sent = True, None, None, None
            self._last_seq = None
            return self.current
        if event.kind in messages.TERMINAL_EVENT_KINDS and self.is_current(event.episode) and self.running:
            self._on_outcome(event)
        if event.kind == "takeover" and self.is_current(event.episode):
            self._sent = None  # the call for help was executed: the plant now waits for the operator
        return None

    def _on_outcome(self, event: messages.Event) -> None:
        pose_seq = event.detail.get("pose_seq")
        if not isinstance(pose_seq, int) or isinstance(pose_seq, bool):
            self.dropped["outcome_without_pose"] += 1
        elif pose_seq == self._last_seq:
            self._drop_held_outcome()
            self._end(event)
        elif self._last_seq is None or pose_seq > self._last_seq:
            self._drop_held_outcome()
            self._held_outcome = event  # its final pose may still be on its way
        else:
            self.dropped["outcome_behind_pose"] += 1

    def _end(self, outcome: messages.Event) -> None:
        self.running, self.outcome = False, outcome

    def _drop_held_outcome(self) -> None:
        if self._held_outcome is not None:
            self.dropped["outcome_pose_never_seen"] += 1
            self._held_outcome = None

    def observe(self, pose: messages.Pose) -> None:
        """See a pose without answering it: it becomes the episode's latest, and ends the episode if a held
        outcome names it (``on_pose`` and ``release_held`` observe every pose they are given)."""
        if not self.is_current(pose.episode):
            return
        self._last_seq = pose.seq
        held = self._held_outcome
        if held is None or not self.running:
            return
        if held.detail["pose_seq"] == pose.seq:
            self._held_outcome = None
            self._end(held)
        elif held.detail["pose_seq"] < pose.seq:  # the episode went on past the pose it named
            self._drop_held_outcome()

    def is_current(self, episode: str) -> bool:
        return self.current is not None and episode == self.current.id

    def is_past(self, episode: str) -> bool:
        """True for an episode that ran before the current one (of the last ``PAST_EPISODES_KEPT``)."""
        return episode in self._past and not self.is_current(episode)

    def on_pose(self, pose: messages.Pose) -> bool:
        """True when ``pose`` is to be answered now: a pose of the running episode other than the one answered
        last (the plant's re-publications of a pose keep its seq). A pose of an episode not announced yet is
        held for ``release_held``."""
        if self.is_past(pose.episode):
            return False  # a late pose of an episode that has ended: stale, not to be held
        if not self.is_current(pose.episode):
            self._held = pose  # perhaps the first pose of an episode whose reset is still on its way
            return False
        self.observe(pose)
        return self._answer(pose)

    def sent(self, command: messages.ModeCommand) -> None:
        """Remember the command answering a pose of the running episode, to send again if it is lost."""
        if self.running and self.is_current(command.episode):
            self._sent = command

    def lost_command(self, event: messages.Event) -> messages.ModeCommand | None:
        """The command to send again: ``event`` is the plant's watchdog still waiting at the pose it answered."""
        sent = self._sent
        if (event.kind != "watchdog" or not self.running or not self.is_current(event.episode) or sent is None
                or event.detail.get("pose_seq") != sent.pose_seq):
            return None
        return sent

    def release_held(self) -> messages.Pose | None:
        """After a reset: the held pose if it belongs to the episode that just started and is to be answered."""
        held, self._held = self._held, None
        if held is None or not self.is_current(held.episode):
            return None
        self.observe(held)
        return held if self._answer(held) else None

    def _answer(self, pose: messages.Pose) -> bool:
        if not self.running or pose.seq == self._answered:
            return False
        self._answered = pose.seq
        return True

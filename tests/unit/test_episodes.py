"""The episode tracker: which episode runs and which poses to answer, whatever order messages come in."""

from shared import gait
from shared import messages as msg
from shared.episodes import EpisodeTracker


def event(kind, episode="p1-1", **detail):
    return msg.Event(robot="hex1", episode=episode, seq=1, stamp=1.0, kind=kind, detail=detail)


def pose(seq, episode="p1-1"):
    return msg.Pose(robot="hex1", episode=episode, seq=seq, stamp=1.0, x=0.0, y=0.0, theta=0.0, measured_seq=seq,
                    height="high", mode=gait.HS, source="" if seq == 0 else "operator")


def test_each_pose_of_the_running_episode_is_answered_once():
    tracker = EpisodeTracker()
    episode = tracker.on_event(event("reset", course="default", seed=4))
    assert episode.id == "p1-1" and episode.course == "default" and episode.seed == 4
    assert tracker.release_held() is None
    assert tracker.on_pose(pose(0)) and not tracker.on_pose(pose(0))  # a re-publication
    assert tracker.on_pose(pose(1)) and not tracker.on_pose(pose(1))
    tracker.on_event(event("goal", pose_seq=1))
    assert not tracker.running and tracker.outcome.kind == "goal"
    assert not tracker.on_pose(pose(2))


def test_nothing_is_answered_before_a_reset():
    tracker = EpisodeTracker()
    assert not tracker.on_pose(pose(0)) and not tracker.running


def test_a_pose_that_overtook_its_reset_is_released_by_it():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    assert not tracker.on_pose(pose(0, "p1-2"))   # the next episode's first pose, its reset still on the way
    tracker.on_event(event("reset", "p1-2"))
    assert tracker.release_held() == pose(0, "p1-2")
    assert not tracker.on_pose(pose(0, "p1-2"))   # its re-publication is not answered again
    assert tracker.on_pose(pose(1, "p1-2"))


def test_poses_of_other_episodes_are_never_answered():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset", "new-1"))
    assert not tracker.on_pose(pose(7, "old-9"))  # the previous plant's last pose
    assert tracker.release_held() is None          # a stale held pose is not released by a later check
    assert tracker.on_pose(pose(0, "new-1"))


def test_a_late_pose_of_the_episode_before_is_stale_and_not_held():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset", "p1-1"))
    tracker.on_event(event("reset", "p1-2"))
    assert not tracker.on_pose(pose(0, "p1-3"))    # the next episode's first pose, its reset on the way
    assert tracker.is_past("p1-1") and not tracker.is_past("p1-2") and not tracker.is_past("p1-3")
    assert not tracker.on_pose(pose(9, "p1-1"))    # a late pose of the episode before
    tracker.on_event(event("reset", "p1-3"))
    assert tracker.release_held() == pose(0, "p1-3")  # the late pose did not take the held slot


def test_an_absurd_seq_changes_nothing_for_the_poses_after_it():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    assert tracker.on_pose(pose(0))
    assert tracker.on_pose(pose(2**63 - 1))     # answered (the plant ignores the answer: not its pose)
    assert tracker.on_pose(pose(0))             # the plant's real pose is answered again
    assert tracker.on_pose(pose(1))
    tracker.on_event(event("reset", "p1-2"))
    assert tracker.on_pose(pose(0, "p1-2"))


def test_an_outcome_of_another_episode_does_not_end_the_running_one():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset", "p1-2"))
    tracker.on_event(event("collision", "p1-1", pose_seq=0))
    assert tracker.running and tracker.on_pose(pose(0, "p1-2"))


def answer(seq, episode="p1-1", mode=gait.HS):
    return msg.ModeCommand(robot="hex1", episode=episode, pose_seq=seq, seq=10 + seq, stamp=1.0, mode=mode,
                           source="operator")


def test_a_lost_command_is_sent_again_when_the_watchdog_names_its_pose():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    assert tracker.on_pose(pose(0))
    tracker.sent(answer(0))
    assert tracker.on_pose(pose(1))
    tracker.sent(answer(1))
    assert tracker.lost_command(event("watchdog", pose_seq=1)) == answer(1)  # the same decision, not a new one
    assert tracker.lost_command(event("watchdog", pose_seq=1)) == answer(1)  # as often as the plant repeats it
    assert tracker.lost_command(event("watchdog", pose_seq=2)) is None       # the plant waits at a pose not answered
    assert tracker.lost_command(event("watchdog", "p0-9", pose_seq=1)) is None
    assert tracker.lost_command(event("goal", pose_seq=1)) is None


def test_nothing_is_sent_again_after_the_episode_or_across_episodes():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    tracker.on_pose(pose(0))
    tracker.sent(answer(0, "p0-9"))                                          # not the running episode: not kept
    assert tracker.lost_command(event("watchdog", pose_seq=0)) is None
    tracker.sent(answer(0))
    tracker.on_event(event("reset", "p1-2"))
    assert tracker.lost_command(event("watchdog", "p1-2", pose_seq=0)) is None
    tracker.on_pose(pose(0, "p1-2"))
    tracker.sent(answer(0, "p1-2"))
    tracker.on_event(event("collision", "p1-2", pose_seq=0))
    assert not tracker.running
    assert tracker.lost_command(event("watchdog", "p1-2", pose_seq=0)) is None


def test_an_executed_call_for_help_is_not_sent_again():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset", supervised=True))
    tracker.on_pose(pose(0))
    tracker.sent(answer(0, mode=gait.HELP))
    tracker.on_event(event("takeover", pose_seq=0))                           # the plant now waits for the operator
    assert tracker.lost_command(event("watchdog", pose_seq=0)) is None


def test_a_forged_outcome_naming_no_pose_or_a_made_up_one_ends_nothing():
    """The probe's attack (issue #31): a goal naming the running episode after 3 steps, with a made-up seq."""
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    for seq in range(4):
        tracker.on_pose(pose(seq))
    forged = msg.Event(robot="hex1", episode="p1-1", seq=1000, stamp=1.0, kind="goal", detail={})
    tracker.on_event(forged)
    tracker.on_event(msg.Event(robot="hex1", episode="p1-1", seq=1000, stamp=1.0, kind="goal",
                               detail={"pose_seq": 1000}))  # held: pose 1000 never comes
    tracker.on_event(event("goal", pose_seq=2))                                           # a pose already behind
    assert tracker.running and tracker.outcome is None
    assert tracker.on_pose(pose(4))            # the episode goes on
    assert tracker.dropped == {"outcome_without_pose": 1, "outcome_behind_pose": 1}
    tracker.on_event(event("collision", pose_seq=4))
    assert not tracker.running and tracker.outcome.kind == "collision"
    assert tracker.dropped["outcome_pose_never_seen"] == 1  # the held forgery, at the real end


def test_a_held_outcome_whose_pose_the_episode_went_past_is_dropped():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    tracker.on_pose(pose(0))
    tracker.on_event(event("goal", pose_seq=1))
    tracker.observe(pose(2))                  # pose 1 never seen, the episode is at 2: not the outcome's end
    assert tracker.running and tracker.dropped == {"outcome_pose_never_seen": 1}
    tracker.observe(pose(1))                 # a late pose 1 no longer confirms it
    assert tracker.running and tracker.outcome is None


def test_an_outcome_that_overtook_its_final_pose_ends_the_episode_at_that_pose():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    assert tracker.on_pose(pose(0)) and tracker.on_pose(pose(1))
    tracker.on_event(event("goal", pose_seq=2))   # its final pose 2 still on the way (another publisher)
    assert tracker.running
    assert not tracker.on_pose(pose(2))           # the final pose: ends the episode, not to be answered
    assert not tracker.running and tracker.outcome.kind == "goal" and not tracker.dropped


def test_a_follower_that_answers_nothing_still_sees_the_final_pose():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    tracker.observe(pose(0))
    tracker.observe(pose(0))                      # a re-publication
    tracker.on_event(event("help", pose_seq=0))
    assert not tracker.running and tracker.outcome.kind == "help"
    assert tracker.on_event(event("reset", "p1-2")) and tracker.running


def test_an_outcome_held_when_the_next_episode_starts_is_counted_and_ends_nothing():
    tracker = EpisodeTracker()
    tracker.on_event(event("reset"))
    tracker.on_event(event("goal", pose_seq=3))  # no pose seen yet: held
    tracker.on_event(event("reset", "p1-2"))
    tracker.observe(pose(3, "p1-2"))
    assert tracker.running and tracker.outcome is None and tracker.dropped == {"outcome_pose_never_seen": 1}

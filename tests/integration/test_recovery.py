"""Recovery without manual steps: a policy killed mid-episode is restarted by its supervisor and picks the running
episode up from the robot's next pose; a plant killed mid-demonstration is restarted and `mimic record` records
that demonstration again and the rest; nobody resets anything."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from services.clients.bus import run_episode, serve_bundle
from services.courses import load_course
from services.experiment import offline
from services.launcher import Supervisor
from services.recordings import list_recordings
from shared import keys, messages

from .conftest import ROBOT, Streamed, alive, children_of, free_port, stats, wait_for

pytestmark = pytest.mark.slow  # services killed mid-episode and mid-demonstration, closed loop


def test_a_policy_killed_mid_episode_comes_back_and_finishes_the_episode(stack, bus):
    course = load_course("default")
    demos = offline.expert_demonstrations(course, n=10, seed=0)
    blob = offline.train(demos.pairs).bundle.to_bytes()
    start = offline.trial_starts(course, 1, seed=4, avoid=demos.starts)[0]
    env = {"MIMIC_POLICY": "bayes", "MIMIC_REALTIME_FACTOR": "20"}  # a step takes 25 ms: time to kill mid-way
    with Supervisor(stack.endpoint, ROBOT, stack.data_dir, extra_env=env, echo=False, restart=True) as group, \
            serve_bundle(bus, "m-recover", blob):
        group.start(["plant", "policy"])
        group.wait_alive(timeout=60)
        wait_for(lambda: stats(bus, "policy")["model_id"] == "m-recover", 30, "the policy to load the model")
        first_policy = group.children["policy"].pid
        killed_at: list[int] = []

        def kill_at_step_10(sample):
            pose = messages.decode(sample.payload.to_bytes(), messages.Pose)
            if pose.seq >= 10 and not killed_at:
                killed_at.append(pose.seq)
                os.kill(first_policy, signal.SIGKILL)

        watcher = bus.declare_subscriber(keys.pose_key(ROBOT), kill_at_step_10)
        result: list = []
        runner = threading.Thread(target=lambda: result.append(run_episode(bus, ROBOT, "default", start=start,
                                                                           seed=7, timeout=90.0)))
        runner.start()
        runner.join(100)
        watcher.undeclare()
        assert result, "the episode never ended"
        episode = result[0]
        assert killed_at and episode.outcome.kind in ("goal", "collision", "help")
        assert int(episode.outcome.detail["steps"]) > killed_at[0]  # it drove on after the kill
        assert group.restarts == {"policy": 1} and group.children["policy"].pid != first_policy
        report = stats(bus, "policy")
        assert report["counters"]["joined_mid_episode"] == 1 and "policy" in alive(bus)
        assert {c.source for c in episode.commands} == {"policy"}


@pytest.mark.parametrize("victim", ["plant", "logger"])
def test_mimic_record_survives_a_service_killed_mid_demonstration_and_records_the_rest(tmp_path, victim):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "MIMIC_REALTIME_FACTOR": "50"}  # steps in real time / 50: the kill lands mid-demonstration
    process = subprocess.Popen([sys.executable, "-m", "services.cli", "record", "--demos", "3", "--seed", "30",
                                "--data", str(tmp_path), "--endpoint", endpoint, "--json"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        pid = wait_for(lambda: children_of(process.pid).get(victim), 60, f"the {victim} to start")
        wait_for(lambda: list(tmp_path.rglob("*.incomplete.mcap")), 60, "the first demonstration to start")
        time.sleep(1.0)
        os.kill(pid, signal.SIGKILL)
        out, err = process.communicate(timeout=300)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, err[-3000:]
    result = json.loads(out.strip().splitlines()[-1])
    assert [d["seed"] for d in result["demos"]] == [30, 31, 32] and all(result["files"])
    lost = [episode for d in result["demos"] for episode in d["lost"]]
    assert len(lost) == 1 and f"{victim} exited with code -9; restarting it" in err
    complete = [r for r in list_recordings(tmp_path) if r.complete]
    assert sorted(str(r.path) for r in complete) == sorted(result["files"])  # exactly the files it reports
    assert all(r.metadata["episode"] not in lost for r in complete)
    # whatever the dead service left of the lost episode is listed as not usable, never as a demonstration
    assert all(r.unusable_reason for r in list_recordings(tmp_path) if r.metadata.get("episode") in lost)


def test_mimic_experiment_finishes_every_trial_when_the_policy_is_killed_mid_evaluation(tmp_path):
    out = tmp_path / "out"
    run = Streamed([sys.executable, "-m", "services.cli", "experiment", "--demos", "3", "--runs", "3", "--policies",
                    "bayes", "--seed", "6", "--data", str(tmp_path / "data"), "--out", str(out), "--json"],
                   env={**os.environ, "MIMIC_REALTIME_FACTOR": "200"})  # about 1 s a trial: the kill lands in one
    try:
        wait_for(lambda: run.said("bayes trial 1/3") or run.process.poll() is not None, 180, "the first trial to end")
        assert run.said("bayes trial 1/3"), "".join(run.err)[-3000:]
        os.kill(children_of(run.pid)["policy"], signal.SIGKILL)  # the second trial is under way
        killed = time.monotonic()
        code = run.wait(timeout=240)
    finally:
        run.kill()
    assert code == 0, "".join(run.err)[-3000:]
    result = json.loads(run.out[-1])
    trials = result["trials"]["bayes"]
    assert len(trials) == 3 and all(t["outcome"] in ("goal", "collision", "help", "timeout") for t in trials)
    assert run.said("policy exited with code -9; restarting it")
    assert json.loads((out / "result.json").read_text())["model_id"] == result["model_id"]
    assert time.monotonic() - killed < 120

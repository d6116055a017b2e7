"""``python -m services.plant [--robot hex1] [--robot-spec hexapod|pipe|gym:<env id>] [--expert module:function]
[--success-return R] [--course default] [--pose-rate-hz 20] [--realtime-factor 0]
[--watchdog-seconds 1] [--occlude-overhead] [--dropout 0.2] [--latency-steps 2] [--mocap-noise-scale 5]
[--slip-scale 2.5]``: run the simulated hexapod on the bus (each flag also ``MIMIC_<NAME>``, e.g.
``MIMIC_DROPOUT=0.2``). The last five are the sensing and actuation faults, off by default
(``services.plant.sim.PlantConditions``). ``--robot-spec gym:CartPole-v1`` runs a Gymnasium env (``pip install
'mimic[gym]'``; its one course is the env id, it ends at the env's own step limit, and its description's default
kernel widths come from ``--expert``'s runs: services/plant/gym.py ``robot_spec``)."""

from __future__ import annotations

import sys
from dataclasses import fields

from pydantic import Field, ValidationInfo, field_validator

from services.plant.service import main
from services.plant.sim import MAX_STEPS, MOCAP_NOISE, PlantConditions
from services.settings import ServiceSettings
from services.zenoh_util import client_config, stop_on_signals
from shared.robot import GYM_PREFIX, SHIPPED, RobotSpec, check_robot_name, gym_env_id, spec_named


#: a fault-free plant: the defaults of the five fault flags
_NO_FAULTS = PlantConditions()


class PlantSettings(ServiceSettings):
    """The simulated hexapod on the bus; the last five flags are sensing and actuation faults, off by default."""

    robot_spec: str = Field(
        "hexapod", description="the robot to simulate: the hexapod (paper §5), the pipe robot (§4; course 'pipe', "
        f"no map, realtime factor 0) or {GYM_PREFIX}<env id>, a Gymnasium env with Discrete actions and a Box "
        "observation (course: the env id, no map, realtime factor 0)")
    expert: str | None = Field(None, description="a Gymnasium robot's expert, module:function or "
                               "path/to/file.py:function, whose runs set its description's default kernel widths "
                               "(default: the shipped one for the env)")
    success_return: float | None = Field(None, description="a Gymnasium episode succeeds at this return (default: "
                                         "the env spec's reward_threshold)")
    course: str = Field("default", description="course used when a reset names no other shipped course")
    pose_rate_hz: float = Field(20.0, gt=0, le=1000, description="rate of mocap pose publication")
    realtime_factor: float = Field(0.0, ge=0, description="0: step as fast as commands come; r: step_duration/r s")
    watchdog_seconds: float = Field(1.0, gt=0, description="idle time after which the watchdog reports a stall")
    mocap_noise: tuple[float, float, float] = Field(MOCAP_NOISE, description="mocap std (m, m, rad)")
    max_steps: int = Field(MAX_STEPS, gt=0, description="steps before an episode times out")
    occlude_overhead: bool = Field(_NO_FAULTS.occlude_overhead,
                                   description="overhead obstacles hide the robot from the motion capture")
    dropout: float = Field(_NO_FAULTS.dropout, description="probability in [0, 1) that a mocap reading is lost")
    latency_steps: int = Field(_NO_FAULTS.latency_steps,
                               description="k: the pose published after step t is the reading of step t - k")
    mocap_noise_scale: float = Field(_NO_FAULTS.mocap_noise_scale, description="multiplies --mocap-noise")
    slip_scale: float = Field(_NO_FAULTS.slip_scale, description="multiplies the gait's slip stds")

    @field_validator("robot_spec")
    @classmethod
    def _robot_spec(cls, value: str) -> str:
        return check_robot_name(value)

    def robot_description(self) -> RobotSpec:
        """The description of the robot to simulate (a Gymnasium env's learned from its expert's runs)."""
        if self.robot_spec in SHIPPED:
            return spec_named(self.robot_spec)
        from services.plant.gym import robot_spec  # Gymnasium is an optional dependency (mimic[gym])

        return robot_spec(gym_env_id(self.robot_spec), self.expert, self.success_return)

    @field_validator(*(field.name for field in fields(PlantConditions)))
    @classmethod
    def _fault(cls, value, info: ValidationInfo):
        PlantConditions(**{info.field_name: value})  # the one check of each fault, PlantConditions'
        return value

    @property
    def conditions(self) -> PlantConditions:
        return PlantConditions(occlude_overhead=self.occlude_overhead, dropout=self.dropout,
                               latency_steps=self.latency_steps, mocap_noise_scale=self.mocap_noise_scale,
                               slip_scale=self.slip_scale)


if __name__ == "__main__":
    settings = PlantSettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("plant")
    main(
        client_config(settings.connect_endpoints),
        settings.robot,
        stop_on_signals(),
        log,
        course=settings.course,
        pose_rate_hz=settings.pose_rate_hz,
        realtime_factor=settings.realtime_factor,
        watchdog_seconds=settings.watchdog_seconds,
        mocap_noise=settings.mocap_noise,
        max_steps=settings.max_steps,
        conditions=settings.conditions,
        robot_spec=settings.robot_description(),
        success_return=settings.success_return,
    )

"""``python -m services.policy [--policy bayes|knn|gmm|bc|off] [--policy-map hex2=bayes,hex3=knn]
[--bayes-config '{"filter": {"n_particles": 400}}'] [--model-id ID] [--worker-id ID]``: drive robots with the imitation policies
(see service.py); with ``--worker-id`` only this worker's share of them among the live workers. Models come over the
bus only: the process reads no files."""

from __future__ import annotations

import sys
from pathlib import Path

from pydantic import Field, ValidationInfo, field_validator

from shared.policy import POLICY_KINDS, BayesConfig
from services.policy.service import OFF, PolicyService, main, parse_policy_map
from services.security.signing import ModelVerifier
from services.settings import ServiceSettings
from services.zenoh_util import client_config, stop_on_signals
from shared import keys


class PolicySettings(ServiceSettings):
    """The imitation policies driving robots with the models that come over the bus (no files are read)."""

    policy: str = Field("bayes", description=f"policy for robots not in the map: bayes, knn, gmm, bc or {OFF}")
    policy_map: str = Field("", description="per-robot policies, e.g. 'hex2=bayes,hex3=knn'")
    bayes_config: dict = Field(default_factory=dict, description="BayesConfig fields to override (JSON object)")
    model_id: str | None = Field(None, description="drive with this model only (default: the newest one)")
    model_verify_key_file: Path | None = Field(None, description="the trainer's Ed25519 public key (PEM): only "
                                               "bundles it signed are loaded")
    worker_id: str | None = Field(None, description="be one policy worker of a fleet: drive only the robots "
                                  "rendezvous hashing gives this worker among the live ones (default: every robot)")
    insecure_unsigned_models: bool = Field(False, description="INSECURE, for local experiments: also load "
                                                 "unsigned model bundles")

    @field_validator("policy")
    @classmethod
    def _kind(cls, value: str) -> str:
        if value not in (*POLICY_KINDS, OFF):
            raise ValueError(f"policy must be one of {(*POLICY_KINDS, OFF)}, got {value!r}")
        return value

    @field_validator("policy_map")
    @classmethod
    def _map(cls, value: str) -> str:
        parse_policy_map(value)
        return value

    @field_validator("model_id", "worker_id")
    @classmethod
    def _ids(cls, value: str | None, info: ValidationInfo) -> str | None:
        return None if value is None else keys.validate_id(value, info.field_name.replace("_", " "))

    @field_validator("bayes_config")
    @classmethod
    def _config(cls, value: dict) -> dict:
        BayesConfig.from_dict(value)
        return value


if __name__ == "__main__":
    settings = PolicySettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("policy")
    verifier = ModelVerifier.from_file(settings.model_verify_key_file, settings.insecure_unsigned_models)
    service = PolicyService(settings.policy, parse_policy_map(settings.policy_map),
                            BayesConfig.from_dict(settings.bayes_config), log, verifier=verifier,
                            pinned_model=settings.model_id, worker_id=settings.worker_id)
    main(client_config(settings.connect_endpoints), settings.robot, stop_on_signals(), log, service)

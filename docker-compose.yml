# The mimic services on one Zenoh router (Docker Compose v2, `docker compose`; the Compose Specification, no
# `version:` key).
#   mimic secrets --out deploy/secrets --tls --owner 1000  # once: credentials, keys, token, certificates (not
#                                                          # committed), owned by the containers' uid 1000
#   docker compose up --build                  # demonstrate on hex1 (expert teleop), imitate on hex2 (policy)
#   curl -X POST localhost:8000/v1/training-jobs -H "Authorization: Bearer $(cat deploy/secrets/trainer.token)" \
#        -H 'content-type: application/json' -d '{}'                                   # hexapod preset
# One image (deploy/Dockerfile; .dockerignore keeps the build context to the package); deploy/mimic.env points
# every client at tls/router:7447 with mutual TLS. Each service gets only its own secrets (/run/secrets/...): its
# role's Zenoh credentials and certificate; the router the user dictionary and deploy/acl.json5 (default deny, one
# rule set per role); the trainer the model signing key and its write token; the policy the key that verifies
# models. Each plant and teleop logs in as its own robot's (plant-hex1, plant-hex2, teleop-hex1; plant-hex3 in the
# two-hosts profile) and may publish only under that robot's keys. Compose mounts each secrets file as it is on
# the host, and the containers run as uid 1000 (the user `mimic` of deploy/Dockerfile) and refuse a secret others
# may read: the owner-only (0600) files `mimic secrets` writes must belong to uid 1000, which `--owner 1000` makes
# so (as root). Demonstrations and models live in named volumes mounted at the logger's and the trainer's
# directories; the policy mounts none: it gets each model bundle over the bus.

x-mimic: &mimic
  image: mimic:latest
  build:
    context: .
    dockerfile: deploy/Dockerfile
  env_file: deploy/mimic.env
  restart: unless-stopped
  depends_on:
    - router

x-alive: &alive
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 20s

services:
  router:
    <<: *mimic
    depends_on: []
    command: ["python", "-m", "services.router"]
    environment:
      MIMIC_ZENOH_LISTEN: tls/0.0.0.0:7447
      MIMIC_ZENOH_USERS_FILE: /run/secrets/zenoh_users
      MIMIC_ZENOH_ACL_FILE: /run/secrets/zenoh_acl
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/router_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/router_tls_key
      # the healthcheck's own client session logs in as the read-only view role
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/view_credentials
    secrets:
      - zenoh_users
      - zenoh_acl
      - tls_ca
      - router_tls_certificate
      - router_tls_key
      - view_credentials
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "router"]

  plant:
    <<: *mimic
    command: ["python", "-m", "services.plant"]
    environment:
      MIMIC_ROBOT: hex1
      MIMIC_COURSE: default
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/plant_hex1_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/plant_hex1_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/plant_hex1_tls_key
    secrets:
      - plant_hex1_credentials
      - tls_ca
      - plant_hex1_tls_certificate
      - plant_hex1_tls_key
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "plant"]

  plant-imitation:
    <<: *mimic
    command: ["python", "-m", "services.plant"]
    environment:
      MIMIC_ROBOT: hex2
      MIMIC_COURSE: default
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/plant_hex2_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/plant_hex2_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/plant_hex2_tls_key
    secrets:
      - plant_hex2_credentials
      - tls_ca
      - plant_hex2_tls_certificate
      - plant_hex2_tls_key
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "plant"]

  logger:
    <<: *mimic
    command: ["python", "-m", "services.logger"]
    environment:
      MIMIC_ROBOT: hex1
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/logger_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/logger_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/logger_tls_key
    secrets:
      - logger_credentials
      - tls_ca
      - logger_tls_certificate
      - logger_tls_key
    volumes:
      - demos:/data/demos
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "logger"]

  teleop:
    <<: *mimic
    command: ["python", "-m", "services.teleop"]
    environment:
      MIMIC_ROBOT: hex1
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/teleop_hex1_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/teleop_hex1_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/teleop_hex1_tls_key
    secrets:
      - teleop_hex1_credentials
      - tls_ca
      - teleop_hex1_tls_certificate
      - teleop_hex1_tls_key
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "teleop"]

  trainer:
    <<: *mimic
    command: ["python", "-m", "services.trainer"]
    environment:
      MIMIC_ROBOT: hex1
      MIMIC_HOST: 0.0.0.0
      MIMIC_PORT: "8000"
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/trainer_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/trainer_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/trainer_tls_key
      MIMIC_TRAINER_TOKEN_FILE: /run/secrets/trainer_token
      MIMIC_MODEL_SIGNING_KEY_FILE: /run/secrets/model_signing_key
    secrets:
      - trainer_credentials
      - tls_ca
      - trainer_tls_certificate
      - trainer_tls_key
      - trainer_token
      - model_signing_key
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - demos:/data/demos:ro
      - models:/data/models
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=5)"]

  policy:
    <<: *mimic
    command: ["python", "-m", "services.policy"]
    environment:
      MIMIC_ROBOT: hex2
      MIMIC_POLICY: "off"
      MIMIC_POLICY_MAP: hex2=bayes
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/policy_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/policy_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/policy_tls_key
      MIMIC_MODEL_VERIFY_KEY_FILE: /run/secrets/model_verify_key
    secrets:
      - policy_credentials
      - tls_ca
      - policy_tls_certificate
      - policy_tls_key
      - model_verify_key
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "policy"]

  view:
    <<: *mimic
    command: ["python", "-m", "services.view"]
    environment:
      MIMIC_ROBOT: hex1
      MIMIC_HOST: 0.0.0.0
      MIMIC_PORT: "8080"
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/view_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/view_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/view_tls_key
    secrets:
      - view_credentials
      - tls_ca
      - view_tls_certificate
      - view_tls_key
    ports:
      - "127.0.0.1:8080:8080"
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/stats', timeout=5)"]

  # the bus live in Foxglove: open ws://localhost:8765 in Foxglove ("Open connection"); read-only (view role)
  foxglove-bridge:
    <<: *mimic
    command: ["python", "-m", "services.foxglove_bridge"]
    environment:
      MIMIC_ROBOT: hex1
      MIMIC_ROBOTS: hex1,hex2,hex3
      MIMIC_HOST: 0.0.0.0
      MIMIC_PORT: "8765"
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/view_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/view_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/view_tls_key
    secrets:
      - view_credentials
      - tls_ca
      - view_tls_certificate
      - view_tls_key
    ports:
      - "127.0.0.1:8765:8765"
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "foxglove_bridge"]

  # --- profile two-hosts (README "Two hosts"): the controller side's router links to the robot side's; a policy
  # worker on it drives hex3, whose plant is on the robot side. On two machines, run `router`, the plants and the
  # logger on the robot's and these on the controller's (with `router` resolving to the robot's host); the router
  # certificate must name both routers: `mimic secrets --out deploy/secrets --tls --owner 1000 --router-host router
  # --router-host controller-router --router-host localhost --router-host 127.0.0.1`.
  #   docker compose --profile two-hosts up --build
  controller-router:
    <<: *mimic
    profiles: ["two-hosts"]
    command: ["python", "-m", "services.router"]
    environment:
      MIMIC_ZENOH_LISTEN: tls/0.0.0.0:7447
      MIMIC_ZENOH_ROUTER_CONNECT: tls/router:7447
      # the healthcheck probes this router itself
      MIMIC_ZENOH_CONNECT: tls/localhost:7447
      MIMIC_ZENOH_USERS_FILE: /run/secrets/zenoh_users
      MIMIC_ZENOH_ACL_FILE: /run/secrets/zenoh_acl
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/router_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/router_tls_key
      # the link to the robot side logs in as the router role (allowed everything: each router enforces the
      # rules on its own clients); its healthcheck session does too
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/router_credentials
    secrets:
      - zenoh_users
      - zenoh_acl
      - tls_ca
      - router_tls_certificate
      - router_tls_key
      - router_credentials
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "router"]

  plant-fleet:
    <<: *mimic
    profiles: ["two-hosts"]
    command: ["python", "-m", "services.plant"]
    environment:
      MIMIC_ROBOT: hex3
      MIMIC_COURSE: default
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/plant_hex3_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/plant_hex3_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/plant_hex3_tls_key
    secrets:
      - plant_hex3_credentials
      - tls_ca
      - plant_hex3_tls_certificate
      - plant_hex3_tls_key
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "plant"]

  controller-policy:
    <<: *mimic
    profiles: ["two-hosts"]
    command: ["python", "-m", "services.policy"]
    depends_on:
      - controller-router
    environment:
      MIMIC_ROBOT: controller-1
      MIMIC_WORKER_ID: controller-1
      MIMIC_POLICY: "off"
      MIMIC_POLICY_MAP: hex3=bayes
      MIMIC_ZENOH_CONNECT: tls/controller-router:7447
      MIMIC_ZENOH_CREDENTIALS_FILE: /run/secrets/policy_credentials
      MIMIC_ZENOH_TLS_CERTIFICATE: /run/secrets/policy_tls_certificate
      MIMIC_ZENOH_TLS_PRIVATE_KEY: /run/secrets/policy_tls_key
      MIMIC_MODEL_VERIFY_KEY_FILE: /run/secrets/model_verify_key
    secrets:
      - policy_credentials
      - tls_ca
      - policy_tls_certificate
      - policy_tls_key
      - model_verify_key
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "policy"]

  # --- profile sweep (docs/sweeps.md): a Dask cluster for `mimic sweep --scheduler tcp://127.0.0.1:8786` and
  # MIMIC_TRAINER_EXECUTOR=dask://dask-scheduler:8786. Workers run the image's mimic, which must be the sweeping
  # client's (the sweep checks the code version); Dask's own comms carry no login: the scheduler is published on
  # the host's loopback only.
  #   docker compose --profile sweep up --build --scale dask-worker=2
  dask-scheduler:
    image: mimic:latest
    build:
      context: .
      dockerfile: deploy/Dockerfile
    profiles: ["sweep"]
    restart: unless-stopped
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    ports:
      - "127.0.0.1:8786:8786"
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 5)"]

  dask-worker:
    image: mimic:latest
    profiles: ["sweep"]
    restart: unless-stopped
    depends_on:
      - dask-scheduler
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nworkers", "1", "--nthreads", "1", "--no-dashboard"]
    environment:
      # as the sweep's local cluster (services.experiment.sweep.worker_environment): no statistical profiler,
      # the event loop's periodic checks less often (each wake-up takes the GIL from the trial's thread)
      DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED: "False"
      DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL: "500ms"
      DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL: "2s"
      DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL: "1s"
      OMP_NUM_THREADS: "1"
      OPENBLAS_NUM_THREADS: "1"
      MKL_NUM_THREADS: "1"

volumes:
  demos:
  models:

# made by `mimic secrets --out deploy/secrets --tls --owner 1000` (deploy/secrets/ is not committed), the ACL among
# them: the committed deploy/acl.json5 for the default robots hex1, hex2, hex3, or for those of `--robots`. Each
# plant and each teleop has its own robot's login (plant-hex1, ...), allowed that robot's keys only.
secrets:
  zenoh_users:
    file: ./deploy/secrets/users.txt
  zenoh_acl:
    file: ./deploy/secrets/acl.json5
  tls_ca:
    file: ./deploy/secrets/tls/ca.pem
  router_tls_certificate:
    file: ./deploy/secrets/tls/router.pem
  router_tls_key:
    file: ./deploy/secrets/tls/router.key
  router_credentials:
    file: ./deploy/secrets/router.credentials
  trainer_token:
    file: ./deploy/secrets/trainer.token
  model_signing_key:
    file: ./deploy/secrets/model-signing.key
  model_verify_key:
    file: ./deploy/secrets/model-verify.pub
  plant_hex1_credentials:
    file: ./deploy/secrets/plant-hex1.credentials
  plant_hex1_tls_certificate:
    file: ./deploy/secrets/tls/plant-hex1.pem
  plant_hex1_tls_key:
    file: ./deploy/secrets/tls/plant-hex1.key
  plant_hex2_credentials:
    file: ./deploy/secrets/plant-hex2.credentials
  plant_hex2_tls_certificate:
    file: ./deploy/secrets/tls/plant-hex2.pem
  plant_hex2_tls_key:
    file: ./deploy/secrets/tls/plant-hex2.key
  plant_hex3_credentials:
    file: ./deploy/secrets/plant-hex3.credentials
  plant_hex3_tls_certificate:
    file: ./deploy/secrets/tls/plant-hex3.pem
  plant_hex3_tls_key:
    file: ./deploy/secrets/tls/plant-hex3.key
  logger_credentials:
    file: ./deploy/secrets/logger.credentials
  logger_tls_certificate:
    file: ./deploy/secrets/tls/logger.pem
  logger_tls_key:
    file: ./deploy/secrets/tls/logger.key
  teleop_hex1_credentials:
    file: ./deploy/secrets/teleop-hex1.credentials
  teleop_hex1_tls_certificate:
    file: ./deploy/secrets/tls/teleop-hex1.pem
  teleop_hex1_tls_key:
    file: ./deploy/secrets/tls/teleop-hex1.key
  trainer_credentials:
    file: ./deploy/secrets/trainer.credentials
  trainer_tls_certificate:
    file: ./deploy/secrets/tls/trainer.pem
  trainer_tls_key:
    file: ./deploy/secrets/tls/trainer.key
  policy_credentials:
    file: ./deploy/secrets/policy.credentials
  policy_tls_certificate:
    file: ./deploy/secrets/tls/policy.pem
  policy_tls_key:
    file: ./deploy/secrets/tls/policy.key
  view_credentials:
    file: ./deploy/secrets/view.credentials
  view_tls_certificate:
    file: ./deploy/secrets/tls/view.pem
  view_tls_key:
    file: ./deploy/secrets/tls/view.key

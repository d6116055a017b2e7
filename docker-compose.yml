# The mimic services on one Zenoh router (docker-compose 1.29 / compose file 3.8).
#   docker-compose up --build          # demonstrate on hex1 (expert teleop), imitate on hex2 (policy)
#   curl -X POST localhost:8000/v1/training-jobs -H 'content-type: application/json' -d '{}'   # hexapod preset
# One image (deploy/Dockerfile); deploy/mimic.env points every client at tcp/router:7447. Demonstrations and
# models live in named volumes mounted at the logger's and the trainer's directories; the policy mounts none:
# it gets each model bundle over the bus.
version: "3.8"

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
      MIMIC_ZENOH_LISTEN: tcp/0.0.0.0:7447
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "router"]

  plant:
    <<: *mimic
    command: ["python", "-m", "services.plant"]
    environment:
      MIMIC_ROBOT: hex1
      MIMIC_COURSE: default
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "plant"]

  plant-imitation:
    <<: *mimic
    command: ["python", "-m", "services.plant"]
    environment:
      MIMIC_ROBOT: hex2
      MIMIC_COURSE: default
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "plant"]

  logger:
    <<: *mimic
    command: ["python", "-m", "services.logger"]
    environment:
      MIMIC_ROBOT: hex1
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
    ports:
      - "8000:8000"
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
    healthcheck:
      <<: *alive
      test: ["CMD", "python", "-m", "services.launcher.healthcheck", "policy"]

volumes:
  demos:
  models:

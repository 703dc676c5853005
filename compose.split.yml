# The real-time executor with one process per component and the virtual CAN hub between sim and driver (the
# `split` placement of rig/placement.py; the commands of rig/launcher.py `plan`, written by `rig compose --placement
# split`, checked by tests/unit/rig/test_compose.py): docker compose -f compose.split.yml up. The placement for
# components across containers or hosts; on a small host every message and frame crossing a socket costs more than
# the 1 kHz loop has (`./run bench`).
x-rig: &rig
  build: .
  image: nancy-rig:latest
  volumes:
    - ./logs:/app/logs
  environment:
    - RIG_RT_PRIORITY=${RIG_RT_PRIORITY:-}   # e.g. RIG_RT_PRIORITY=10 docker compose up: SCHED_FIFO processes
  cap_add: [SYS_NICE]

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["--no-multicast-scouting", "--listen", "tcp/0.0.0.0:7447"]
  canbus:
    build: .
    image: nancy-rig:latest
    depends_on: [zenoh]
    command: ["service", "canbus", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536", "--listen", "0.0.0.0:29536"]
  recorder:
    <<: *rig
    depends_on: [zenoh, canbus]
    command: ["service", "recorder", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  sim:
    <<: *rig
    depends_on: [zenoh, canbus, recorder]
    command: ["service", "sim", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  controller:
    <<: *rig
    depends_on: [zenoh, canbus, recorder, sim]
    command: ["service", "controller", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  human:
    <<: *rig
    depends_on: [zenoh, canbus, recorder, sim, controller]
    command: ["service", "human", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  driver:
    <<: *rig
    depends_on: [zenoh, canbus, recorder, sim, controller, human]
    command: ["service", "driver", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]

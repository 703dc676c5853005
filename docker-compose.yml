# The real-time executor's processes (the same commands as rig/launcher.py: tests/test_compose.py checks it).
# `docker compose up` brings up the Nancy wrist rig with zero-force regulation; logs land in ./logs. Another
# scenario and law: RIG_SCENARIO=scenarios/arm_ch6_zero_force.toml RIG_LAW=zero_force_p2p docker compose up
# (an arm scenario's human service has nothing to do: its limb is physics in sim).
# For a real CAN bus, give sim no role (remove it) and point [bus] at socketcan/can0 with network_mode: host.
x-rig: &rig
  build: .
  image: nancy-rig:latest
  volumes:
    - ./logs:/app/logs
  environment:
    - RIG_RT_PRIORITY=${RIG_RT_PRIORITY:-}   # e.g. RIG_RT_PRIORITY=10 docker compose up: SCHED_FIFO processes
  cap_add: [SYS_NICE]
  depends_on: [zenoh, canbus]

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
    command: ["service", "recorder", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  sim:
    <<: *rig
    command: ["service", "sim", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  controller:
    <<: *rig
    command: ["service", "controller", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  human:
    <<: *rig
    command: ["service", "human", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  driver:
    <<: *rig
    depends_on: [zenoh, canbus, sim, controller, recorder]
    command: ["service", "driver", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]

# The real-time executor's processes in the fast-loop placement (rig/placement.py), the commands of rig/launcher.py
# `plan`, written by `rig compose` (tests/unit/rig/test_compose.py checks it): sim, controller, driver and the human
# emulator in one process, the recorder beside it on batched messages. One process per component: docker compose
# -f compose.split.yml up; another placement: rig compose --placement 'sim,driver/controller' > my.yml.
# `docker compose up` brings up the Nancy wrist rig with zero-force regulation; logs land in ./logs. Another
# scenario and law: RIG_SCENARIO=scenarios/arm_ch6_zero_force.toml RIG_LAW=zero_force_p2p docker compose up
# (an arm scenario's human emulator has nothing to do: its limb is physics in sim).
# For a real CAN bus: remove sim from the fast-loop command and point [bus] at socketcan/can0 with network_mode: host.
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
  recorder:
    <<: *rig
    depends_on: [zenoh]
    command: ["service", "recorder", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536"]
  sim-controller-human-driver:
    <<: *rig
    depends_on: [zenoh, recorder]
    command: ["service", "sim,controller,human,driver", "--scenario", "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}", "--law", "${RIG_LAW:-zero_force}", "--log", "logs/compose.mcap", "--zenoh", "tcp/zenoh:7447", "--can-channel", "canbus:29536", "--batch", "0.02"]

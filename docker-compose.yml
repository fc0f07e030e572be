# The live fleet in containers: `docker compose up`, then open http://127.0.0.1:9090
#
#   netem   the acoustic medium and the fleet clock; Zenoh hub on tcp/netem:7447
#   record  every message into ./runs/${SHOAL_RUN:-paper}.mcap (finished at the end)
#   view    the Rerun web viewer, published on the host's loopback (9090, data 9876)
#   auv1-3  the paper's three vehicles, one container each
#   ros2    (profile "ros2") the fleet as ROS 2 topics on rmw_zenoh (shoal ros2, docs/ROS2.md):
#             docker compose --profile ros2 up; ROS 2 nodes on the host connect to
#             tcp/127.0.0.1:${SHOAL_ROS2_PORT:-7449} (ZENOH_CONFIG_OVERRIDE, docs/ROS2.md)
#   agent   (profile "extra") add a vehicle at run time:
#             docker compose run --rm agent --id auv4 --path helix --path-offset 0,0,5 \
#               --start 5,-25,10 --gamma0 60 --hears auv3 --heard-by auv3
#   fleet   (profile "hosted") the scenario's vehicles hosted together in one container
#             (shoal agent --ids), in place of auv1-3; for a larger fleet, one such container
#             per share, each with its own ids:
#             SHOAL_IDS=auv1..auv3 docker compose --profile hosted up netem record view fleet
#             docker compose run -d --rm agent --ids v50..v99      # a second share
#   analyze (profile "tools") the metrics of a recording, without Python on the host:
#             docker compose run --rm analyze /runs/paper.mcap [--plots /runs/paper-plots]
#
# Every process listens on its container's interface and connects to netem; Zenoh's
# multicast scouting is off (shoal's default), so peers meet through netem's gossip.
# Settings (environment or an .env file beside this one):
#   SHOAL_SCENARIO  file under ./scenarios (default paper.toml; mounted, so edits need no build)
#   SHOAL_RTF       real-time factor (default 5: the paper's 1000 s in 3 min 20 s)
#   SHOAL_OPTS      extra options for every process, e.g. "--set clock.duration_s=300"
#   SHOAL_RUN       recording name (default paper)
#   SHOAL_IDS       the vehicles the "fleet" service hosts (profile hosted; default auv1..auv3)
#   SHOAL_PLUGINS   a host folder of plugin modules, mounted on every container's PYTHONPATH
#                   (default ./examples/plugins), e.g. SHOAL_OPTS="--set
#                   coordination.law=shoal_saturated:SaturatedConsensus" (docs/EXTENDING.md)
#   SHOAL_WEB_PORT, SHOAL_GRPC_PORT   viewer ports (default 9090, 9876)
#   SHOAL_ROS2_PORT the host port ROS 2 nodes connect to (default 7449); SHOAL_ROS2_OPTS more
#                   shoal ros2 options, e.g. "--vehicle auv4 --hears auv3 --heard-by auv3"
#   SHOAL_RUNS      the host folder recordings go to (default ./runs); the recording belongs to
#                   whoever owns that folder (the recorder starts as root, creates the file, gives
#                   it to the folder's owner and drops root)
#   SHOAL_READY_TIMEOUT_S  how long netem waits for the recorder, the viewer and the vehicles (120);
#                   it will not start a run without its recorder
#   SHOAL_BASE_IMAGE  base of the images (default python:3.11-slim; without a registry,
#                     docker/base-image.sh builds shoal-base:bookworm)

x-build: &build
  context: .
  target: core
  args:
    BASE_IMAGE: ${SHOAL_BASE_IMAGE:-python:3.11-slim}

x-shoal: &shoal
  build: *build
  image: shoal:core
  pull_policy: build
  init: true
  networks: [fleet]
  volumes:
    - ./scenarios:/app/scenarios:ro
    # a folder of plugins (docs/EXTENDING.md), on every process's PYTHONPATH: a scenario names
    # them as "module:Class"; default the example package, examples/plugins
    - ${SHOAL_PLUGINS:-./examples/plugins}:/app/plugins:ro
  environment:
    SHOAL_GIT_REVISION: ${SHOAL_GIT_REVISION:-unknown}
    PYTHONPATH: /app/plugins
  stop_grace_period: 15s

x-vehicle: &vehicle
  <<: *shoal
  # a vehicle that never hears a clock (netem refused to start, say) gives up and says so
  entrypoint: ["shoal", "agent", "--clock-timeout-s", "${SHOAL_CLOCK_TIMEOUT_S:-300}"]
  depends_on:
    netem:
      condition: service_healthy
  restart: "no"

services:
  netem:
    <<: *shoal
    command: >-
      netem -s scenarios/${SHOAL_SCENARIO:-paper.toml} --rtf ${SHOAL_RTF:-5} ${SHOAL_OPTS:-}
      -l tcp/0.0.0.0:7447 --require recorder --wait-for viewer
      --ready-timeout-s ${SHOAL_READY_TIMEOUT_S:-120} --exit-at-end
    healthcheck:
      # netem's Zenoh listener accepts TCP: the others can connect (bash, not python: cheap)
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/7447"]
      interval: 2s
      timeout: 3s
      retries: 30

  record:
    <<: *shoal
    # root only to create the file in ./runs, whoever owns it; then the owner's uid (or 1000)
    user: "0:0"
    command: >-
      record -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-}
      -o /runs/${SHOAL_RUN:-paper}.mcap -e tcp/netem:7447 -l tcp/0.0.0.0:7447 --exit-at-end
      --as-folder-owner
    volumes:
      - ./scenarios:/app/scenarios:ro
      - ${SHOAL_RUNS:-./runs}:/runs
    environment:
      SHOAL_GIT_REVISION: ${SHOAL_GIT_REVISION:-unknown}
      SHOAL_OUT: /runs/${SHOAL_RUN:-paper}.mcap
    healthcheck:
      # the recording has its header: the recorder is up and writing
      test: ["CMD-SHELL", "test -s \"$$SHOAL_OUT\""]
      interval: 5s
      timeout: 3s
      retries: 30
    depends_on:
      netem:
        condition: service_healthy
    stop_grace_period: 30s    # SIGTERM finishes the file (summary and indexes)
    cpu_shares: 512           # behind the vehicles and netem when CPU is short: it only buffers

  view:
    <<: *shoal
    build:
      <<: *build
      target: viewer
    image: shoal:viewer
    # drawing is the heaviest role (~1 core at rtf 20) and the least urgent: when CPU is
    # short the kernel serves the vehicles and netem first, the viewer drops telemetry
    cpu_shares: 128
    command: >-
      view -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-} --bind 0.0.0.0
      --web-port ${SHOAL_WEB_PORT:-9090} --grpc-port ${SHOAL_GRPC_PORT:-9876}
      -e tcp/netem:7447 -l tcp/0.0.0.0:7447
    ports:
      # published on the host's loopback only; the page tells the browser to fetch the
      # data from 127.0.0.1:<grpc port>, so both numbers are the same inside and out
      - "127.0.0.1:${SHOAL_WEB_PORT:-9090}:${SHOAL_WEB_PORT:-9090}"
      - "127.0.0.1:${SHOAL_GRPC_PORT:-9876}:${SHOAL_GRPC_PORT:-9876}"
    environment:
      SHOAL_GIT_REVISION: ${SHOAL_GIT_REVISION:-unknown}
      SHOAL_WEB_PORT: ${SHOAL_WEB_PORT:-9090}
    healthcheck:
      # the web viewer answers HTTP 200
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/$$SHOAL_WEB_PORT && printf 'GET / HTTP/1.0\\r\\n\\r\\n' >&3 && read -r status <&3 && [[ $$status == *' 200 '* ]]"]
      interval: 10s
      timeout: 3s
      retries: 30
    depends_on:
      netem:
        condition: service_healthy

  auv1:
    <<: *vehicle
    command: >-
      -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-} --id auv1
      -e tcp/netem:7447 -l tcp/0.0.0.0:7447

  auv2:
    <<: *vehicle
    command: >-
      -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-} --id auv2
      -e tcp/netem:7447 -l tcp/0.0.0.0:7447

  auv3:
    <<: *vehicle
    command: >-
      -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-} --id auv3
      -e tcp/netem:7447 -l tcp/0.0.0.0:7447

  # several vehicles in one container, each its own participant on the bus (shoal agent --ids)
  fleet:
    <<: *vehicle
    profiles: [hosted]
    command: >-
      -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-} --ids ${SHOAL_IDS:-auv1..auv3}
      -e tcp/netem:7447 -l tcp/0.0.0.0:7447

  # the fleet as a ROS 2 node; its ROS side published on the host's loopback only
  ros2:
    <<: *shoal
    profiles: [ros2]
    cpu_shares: 256           # an observer: behind the vehicles and netem when CPU is short
    command: >-
      ros2 -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-} ${SHOAL_ROS2_OPTS:-}
      -e tcp/netem:7447 -l tcp/0.0.0.0:7447 --ros-listen tcp/0.0.0.0:7449
    ports:
      - "127.0.0.1:${SHOAL_ROS2_PORT:-7449}:7449"
    depends_on:
      netem:
        condition: service_healthy

  # `docker compose run --rm agent --id ID ...`: the arguments follow `shoal agent`
  # (see `docker compose run --rm agent --help`).
  agent:
    <<: *vehicle
    profiles: [extra]
    entrypoint: >-
      shoal agent --clock-timeout-s ${SHOAL_CLOCK_TIMEOUT_S:-300}
      -s scenarios/${SHOAL_SCENARIO:-paper.toml} ${SHOAL_OPTS:-}
      -e tcp/netem:7447 -l tcp/0.0.0.0:7447
    command: []

  # `docker compose run --rm analyze /runs/RUN.mcap ...`: `shoal analyze` on ./runs
  analyze:
    <<: *shoal
    profiles: [tools]
    user: "0:0"          # to write figures into ./runs whoever owns it; they go to its owner
    entrypoint: ["shoal", "analyze", "--as-folder-owner"]
    command: ["/runs/${SHOAL_RUN:-paper}.mcap"]
    volumes:
      - ${SHOAL_RUNS:-./runs}:/runs
    networks: []

networks:
  fleet: {}

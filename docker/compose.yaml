# mpc-track with Docker Compose. From the repository root:
#
#   mkdir -p out                                             # before anything: see below
#   docker compose -f docker/compose.yaml build                  # the image, once
#   docker compose -f docker/compose.yaml --profile simulate up  # the paper-r50 simulation into ./out
#   docker compose -f docker/compose.yaml --profile fleet up     # simulated fleet + tracking service
#   docker compose -f docker/compose.yaml --profile display up   # ... and the live display
#   docker compose -f docker/compose.yaml --profile campaign up  # Dask scheduler, 2 workers, a campaign
#
# Create ./out first, or Docker creates it owned by root and the unprivileged containers cannot
# write there; MPC_UID / MPC_GID default to 1000, the image's own user. Every service shares the
# one network `mpc-track`, where they find each other by service name.
#
# The fleet profile's `sitl` and `serve` subcommands and the display's `view` are being built
# (issue 12 lists them): their options here follow their command lines as designed.

x-mpc-track: &mpc-track
  image: mpc-track
  build:
    context: ..
    dockerfile: docker/Dockerfile
  user: "${MPC_UID:-1000}:${MPC_GID:-1000}"
  volumes:
    - ../out:/data/out
  networks: [mpc-track]

services:
  # the in-process paper-r50 mission (the image's own command); in a profile like the others, so
  # that each profile starts exactly its own services
  simulate:
    <<: *mpc-track
    profiles: [simulate]

  # --- the simulated fleet and the tracking service, as on the water ------------------------
  sitl:
    <<: *mpc-track
    profiles: [fleet, display]
    # three simulated ArduPilot Rover boats: MAVLink to the service, their receivers' $TBR lines too
    command: ["sitl", "--boats", "3", "--gcs", "udp:service:14550", "--tbr", "udp:service:5500",
              "--listen", "0.0.0.0:14560", "--target", "fish", "--truth", "/data/out/fleet/truth.jsonl"]

  service:
    <<: *mpc-track
    profiles: [fleet, display]
    command: ["serve", "--mavlink", "udpin:0.0.0.0:14550", "--tbr", "udp:0.0.0.0:5500",
              "--out", "/data/out/service"]
    depends_on: [sitl]

  display:
    <<: *mpc-track
    profiles: [display]
    command: ["view", "--connect", "service", "--host", "0.0.0.0", "--port", "8080"]
    ports: ["127.0.0.1:8080:8080"]
    depends_on: [service]

  # --- a campaign on a Dask cluster: `dask scheduler`, `dask worker`s, and the campaign client --
  scheduler:
    <<: *mpc-track
    profiles: [campaign]
    entrypoint: ["dask", "scheduler"]
    command: ["--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    ports: ["127.0.0.1:8787:8787"]  # the Dask dashboard

  worker:
    <<: *mpc-track
    profiles: [campaign]
    entrypoint: ["dask", "worker"]
    # one single-threaded worker process per container; scale with --scale worker=N
    command: ["tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1", "--no-dashboard"]
    deploy:
      replicas: 2
    depends_on: [scheduler]

  campaign:
    <<: *mpc-track
    profiles: [campaign]
    # the workers write nothing: results come back to this client, which writes /data/out/campaign
    command: ["campaign", "--scenario", "paper-r50", "--vary", "seed", "--runs", "40",
              "--scheduler", "tcp://scheduler:8786", "--out", "/data/out/campaign", "--no-progress"]
    depends_on: [scheduler, worker]

networks:
  mpc-track: {}

# mpc-track with Docker Compose. From the repository root:
#
#   mkdir -p out                                             # before anything: see below
#   docker compose -f docker/compose.yaml build                  # the image, once
#   docker compose -f docker/compose.yaml --profile run up       # the main job (image default) into ./out
#   docker compose -f docker/compose.yaml --profile fleet up     # fleet and service as separate containers
#   docker compose -f docker/compose.yaml --profile campaign up  # Dask scheduler, 2 workers, a campaign
#
# Create ./out first, or Docker creates it owned by root and the unprivileged containers cannot
# write there; MPC_UID / MPC_GID default to 1000, the image's own user. Every service shares the
# one network `mpc-track`, where they find each other by service name.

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
  # the image's own command, `mpc-track run`: fleet and service in one process over loopback; in a
  # profile like the others, so that each profile starts exactly its own services
  run:
    <<: *mpc-track
    profiles: [run]

  # --- the simulated fleet and the tracking service, as on the water ------------------------
  service:
    <<: *mpc-track
    profiles: [fleet]
    # listens for the boats' MAVLink and the receivers' $TBR lines; sets GUIDED and arms the boats;
    # its display on the host's loopback only (the page's address with its token is in the log:
    # `docker compose logs service | grep display:`)
    command: ["serve", "--mavlink", "udpin:0.0.0.0:14550", "--tbr", "udpin:0.0.0.0:5005", "--sysids", "1,2,3",
              "--arm", "--out", "/data/out/service", "--http", "0.0.0.0:8765"]
    ports: ["127.0.0.1:8765:8765"]

  sitl:
    <<: *mpc-track
    profiles: [fleet]
    # three simulated ArduPilot Rover boats in real time, sending to the service by its name; the
    # truth log lands beside the service's run log, so `mpc-track report /data/out/service` scores it
    command: ["sitl", "--boats", "3", "--gcs", "udp:service:14550", "--tbr", "udp:service:5005",
              "--listen", "0.0.0.0:14560", "--target", "fish", "--truth", "/data/out/service/truth.jsonl"]
    depends_on: [service]

  # a recorded run replayed in the display (`--profile view`; the token is in its log)
  view:
    <<: *mpc-track
    profiles: [view]
    command: ["view", "/data/out/service", "--http", "0.0.0.0:8766"]
    ports: ["127.0.0.1:8766:8766"]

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

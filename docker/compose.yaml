# docker compose -f docker/compose.yaml up --build
# Runs the paper-r50 simulation and writes into ./out at the repository root. Create that folder first
# (mkdir -p out), or Docker creates it owned by root and the unprivileged container cannot
# write there; MPC_UID / MPC_GID default to 1000, the image's own user.
services:
  simulate:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: mpc-track
    user: "${MPC_UID:-1000}:${MPC_GID:-1000}"
    command: ["simulate", "--scenario", "paper-r50", "--out", "/data/out", "--no-progress"]
    volumes:
      - ../out:/data/out

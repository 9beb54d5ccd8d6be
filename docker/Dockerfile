# syntax=docker/dockerfile:1
# mpc-track image: the `mpc-track` command, running the paper-r50 simulation by default.
#
# Build from the repository root (the build context must hold pyproject.toml and the packages):
#     docker build -f docker/Dockerfile -t mpc-track .
# Run the simulation, writing summary.json and the PNG plots into ./out on the host:
#     mkdir -p out && docker run --rm --user "$(id -u):$(id -g)" -v "$PWD/out:/data/out" mpc-track
# Any other subcommand or option: docker run --rm mpc-track simulate --help
#
# Written without a Docker engine at hand (the development machines have none): it has not
# been built here yet. Every dependency ships manylinux wheels except filterpy, a pure-Python
# sdist, so no compiler is needed.

ARG PYTHON_VERSION=3.11

# --- build stage: turn the project and its dependencies into wheels -------------------------
FROM python:${PYTHON_VERSION}-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
# Only what the package needs (.dockerignore keeps the rest out of the context as well).
COPY pyproject.toml README.md ./
COPY models/ models/
COPY mpc_track/ mpc_track/
COPY services/ services/
RUN pip wheel --wheel-dir /wheels .

# --- runtime stage: install the wheels, nothing else -----------------------------------------
FROM python:${PYTHON_VERSION}-slim
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links=/wheels mpc-track \
 && useradd --create-home --uid 1000 --shell /usr/sbin/nologin mpc \
 && mkdir -p /data/out \
 && chown -R mpc:mpc /data
USER mpc
WORKDIR /data
VOLUME ["/data"]
ENTRYPOINT ["mpc-track"]
CMD ["simulate", "--scenario", "paper-r50", "--out", "/data/out"]

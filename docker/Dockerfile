# syntax=docker/dockerfile:1
# mpc-track image: the `mpc-track` command (and Dask's `dask scheduler` / `dask worker` for
# campaigns), running the main job by default: the simulated fleet and the tracking service
# together over loopback MAVLink (`mpc-track run`).
#
# Build from the repository root (the build context must hold pyproject.toml and the packages):
#     docker build -f docker/Dockerfile -t mpc-track .
# Run the main job, writing run.jsonl, summary.json and the PNG plots into ./out on the host:
#     mkdir -p out && docker run --rm --user "$(id -u):$(id -g)" -v "$PWD/out:/data/out" mpc-track
# Any other subcommand or option: docker run --rm mpc-track simulate --help
# The fleet, the service and a Dask cluster for campaigns: docker/compose.yaml.
#
# Written without a Docker engine at hand (the development machines have none): hadolint checks
# it in the tests (tests/test_docker.py), but it has not been built here. Every dependency ships
# wheels (manylinux for x86_64 and aarch64, or pure Python), so no compiler is needed, at build
# time or at run time.

ARG PYTHON_VERSION=3.11

# --- build stage: turn the project and its dependencies into wheels -------------------------
FROM python:${PYTHON_VERSION}-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
# Only what the package needs (.dockerignore keeps the rest out of the context as well). The
# three folders install as mpc_track, mpc_track.models and mpc_track.services (setuptools'
# package-dir mapping in pyproject.toml), so all three must be here.
COPY pyproject.toml README.md requirements.lock ./
COPY models/ models/
COPY mpc_track/ mpc_track/
COPY services/ services/
# The dependencies at the versions of requirements.lock, the set the tests passed with (.ci/run
# installs the same); it pins wheels for x86_64 and aarch64 alike, so the image builds for both.
RUN pip wheel --wheel-dir /wheels -c requirements.lock .

# --- runtime stage: install the wheels, nothing else -----------------------------------------
FROM python:${PYTHON_VERSION}-slim
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg
# The project's own wheel by its path (its version is the one just built); its dependencies
# from the same folder, never from an index.
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links=/wheels /wheels/mpc_track-*.whl \
 && useradd --create-home --uid 1000 --user-group --shell /usr/sbin/nologin mpc \
 && mkdir -p /data/out \
 && chown -R 1000:1000 /data
USER 1000:1000
WORKDIR /data
VOLUME ["/data"]
# The runtimes import with their dependencies (a broken or partial install fails here).
HEALTHCHECK --interval=60s --timeout=20s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import mpc_track.services.sim.simulation, mpc_track.services.campaign"]
ENTRYPOINT ["mpc-track"]
# The main job on the simulated fleet: a 700 s mission at 20x (about 35 s of wall time).
CMD ["run", "--out", "/data/out"]

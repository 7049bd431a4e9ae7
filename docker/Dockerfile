# syntax=docker/dockerfile:1
# One slim image for every teleop component (master, slave, channel, record, dashboard, sim, ...).
#   docker compose -f docker/docker-compose.yml up --build        (from the repo root)
#   docker build -f docker/Dockerfile -t teleop .                  (context: the repo root)
# pip, the build backend and the runtime dependencies are installed at their versions in
# requirements.lock (scripts/lock.sh writes it; scripts/setup.sh installs the same pins); the process
# runs as an unprivileged user.
ARG PYTHON_VERSION=3.11.7
FROM python:${PYTHON_VERSION}-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/var/cache/teleop/numba

# The uid should own the secrets you mount (docker/secure): build with --build-arg UID=$(id -u).
# --non-unique: a uid the image already has (0 when built by root, whose secrets are root's 0600
# files) becomes the name teleop too, instead of failing the build.
ARG UID=1000
RUN useradd --non-unique --uid "${UID}" --user-group --create-home --shell /usr/sbin/nologin teleop \
 && install -d -o teleop -g teleop /runs /var/cache/teleop/numba

WORKDIR /app
# Dependencies first: this layer only changes when the lock or pyproject.toml does. pip and
# [build-system] requires, then [project] dependencies, each constrained to the lock.
COPY requirements.lock pyproject.toml ./
RUN python -c 'import tomllib; p = tomllib.load(open("pyproject.toml", "rb")); \
open("/tmp/build.txt", "w").write("\n".join(["pip", *p["build-system"]["requires"]])); \
open("/tmp/runtime.txt", "w").write("\n".join(p["project"]["dependencies"]))' \
 && pip install -c requirements.lock -r /tmp/build.txt \
 && pip install -c requirements.lock -r /tmp/runtime.txt \
 && rm /tmp/build.txt /tmp/runtime.txt

COPY README.md ./
COPY teleop teleop
COPY shared shared
COPY master_site master_site
COPY slave_site slave_site
COPY channel channel
COPY dashboard dashboard
COPY recorder recorder
RUN pip install -c requirements.lock --no-build-isolation . && pip check && rm -rf /app/build
COPY docker/healthcheck.py /usr/local/lib/teleop/healthcheck.py

USER teleop
WORKDIR /home/teleop
# Compile the numba kernels once, here, so a container (or a restart) does not spend ~20 s in the JIT.
RUN teleop sim paper_loss2 --duration 0.2 > /dev/null

VOLUME ["/runs"]
EXPOSE 8080
ENTRYPOINT ["teleop"]
CMD ["--help"]

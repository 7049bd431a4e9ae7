# syntax=docker/dockerfile:1
# One slim image for every teleop component (master, slave, channel, record, dashboard, sim, ...).
#   docker compose -f docker/docker-compose.yml up --build        (from the repo root)
#   docker build -f docker/Dockerfile -t teleop .                  (context: the repo root)
# Runtime dependencies are pinned by docker/constraints.txt (docker/freeze_constraints.py writes it
# from the tested venv); the process runs as an unprivileged user.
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
# Dependencies first: this layer only changes when the pins do.
COPY docker/constraints.txt docker/constraints.txt
RUN pip install -r docker/constraints.txt

COPY pyproject.toml README.md ./
COPY teleop teleop
COPY shared shared
COPY master_site master_site
COPY slave_site slave_site
COPY channel channel
COPY dashboard dashboard
RUN pip install --no-deps . && pip check && rm -rf /app/build
COPY docker/healthcheck.py /usr/local/lib/teleop/healthcheck.py

USER teleop
WORKDIR /home/teleop
# Compile the numba kernels once, here, so a container (or a restart) does not spend ~20 s in the JIT.
RUN teleop sim paper_loss2 --duration 0.2 > /dev/null

VOLUME ["/runs"]
EXPOSE 8080
ENTRYPOINT ["teleop"]
CMD ["--help"]

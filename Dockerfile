# TorqueLab dashboard image.
#
#   docker build -t torquelab .
#   docker run --rm -p 8080:8080 torquelab          # then open http://localhost:8080/
#
# The base image is a build argument so that a locally made base can stand in for the
# official one (see .ci/image-check); whatever it is, it must provide python3 (>= 3.11) with venv.
# Two stages: the builder makes a virtual environment with the dependencies read from
# pyproject.toml and the project installed in place; the runtime stage copies it, without
# build caches, and runs it as an unprivileged user.
ARG BASE_IMAGE=python:3.12-slim

FROM ${BASE_IMAGE} AS builder
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/torquelab/venv
WORKDIR /opt/torquelab/src
# 1. Third-party dependencies, exactly as pyproject.toml lists them (a layer that is rebuilt
#    only when pyproject.toml changes).
COPY pyproject.toml README.md ./
RUN python3 -c "import tomllib; deps = tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']; print(chr(10).join(deps))" > /opt/torquelab/requirements.txt \
 && /opt/torquelab/venv/bin/python3 -m pip install -r /opt/torquelab/requirements.txt
# 2. The project. Installed in place (editable), because the data in assets/ is read from the
#    source tree next to core/ and app/, exactly as in a `make` checkout.
COPY core ./core
COPY app ./app
COPY assets ./assets
#    Everything is made readable for the unprivileged runtime user, whatever the modes in the
#    build context (files written locally with 0600 would otherwise be unreadable).
RUN /opt/torquelab/venv/bin/python3 -m pip install --no-deps -e . \
 && /opt/torquelab/venv/bin/python3 -m compileall -q core app \
 && chmod -R a+rX /opt/torquelab \
 && /opt/torquelab/venv/bin/torquelab --help > /dev/null

FROM ${BASE_IMAGE}
ENV PATH=/opt/torquelab/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin torquelab
# A C compiler for core/compiled.py: large solves (laps at 3-5 m) evaluate the NLP's derivatives
# as C built once per container and cached in ~/.cache/torquelab/compiled (0.7-0.9 x the
# interpreted wall time of a lap; docs/docker.md). A base without apt-get keeps CasADi's interpreter.
RUN if command -v apt-get > /dev/null; then \
      apt-get update \
      && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends gcc libc6-dev \
      && rm -rf /var/lib/apt/lists/*; \
    else echo "no apt-get in the base image: solves use CasADi's interpreter"; fi
COPY --from=builder /opt/torquelab /opt/torquelab
USER torquelab
WORKDIR /home/torquelab
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python3", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/', timeout=4).status == 200 else 1)"]
CMD ["torquelab", "serve", "--host", "0.0.0.0"]

# One image for every appliance of the cell: `docker run IMAGE <appliance>` runs
# `python -m appliances.<appliance>`, exactly what `eplcell up` starts (see docker/entrypoint.sh).
#
# BASE: any image with python3 >= 3.11 and its venv module. The default is the official slim
# Python image; an offline build uses a locally imported one (tests/compose does that, from
# Debian packages) together with PIP_NO_INDEX=1 and the wheels put in docker/wheels/.
ARG BASE=python:3.11-slim
FROM ${BASE}

# 1: install only from docker/wheels/ (no package index is contacted)
ARG PIP_NO_INDEX=0

ENV VIRTUAL_ENV=/opt/eplcell \
    PATH=/opt/eplcell/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    EPLCELL_DATA=/data

# 1) the dependencies alone: pyproject.toml without the packages builds an empty eplcell that
#    pulls them in, so this (slow, large) layer is reused while only the source changes
COPY pyproject.toml README.md /src/
COPY docker/wheels/ /tmp/wheels/
RUN set -eu; \
    if [ "$PIP_NO_INDEX" = 1 ]; then export PIP_NO_INDEX=1; else unset PIP_NO_INDEX; fi; \
    python3 -m venv /opt/eplcell; \
    pip install --no-cache-dir --find-links /tmp/wheels "setuptools>=68" wheel; \
    pip install --no-cache-dir --find-links /tmp/wheels --no-build-isolation /src; \
    rm -rf /tmp/wheels /src/build /src/*.egg-info

# 2) the project itself
COPY epl /src/epl
COPY appliances /src/appliances
COPY eplcell /src/eplcell
COPY epltools /src/epltools
RUN set -eu; \
    pip install --no-cache-dir --no-index --no-deps --no-build-isolation --force-reinstall /src; \
    rm -rf /src; \
    python -c "import epl.device, epl.transport.raw, epltools.pcap, appliances.mn_panel, appliances.cn_camera, appliances.plant"; \
    mkdir -p /data /run/eplcell

COPY docker/entrypoint.sh docker/healthcheck.py docker/capture.py /usr/local/lib/eplcell/
RUN chmod 0755 /usr/local/lib/eplcell/entrypoint.sh

WORKDIR /data
ENTRYPOINT ["/usr/local/lib/eplcell/entrypoint.sh"]
HEALTHCHECK --interval=2s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "/usr/local/lib/eplcell/healthcheck.py"]
CMD ["--help"]

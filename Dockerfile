# One file, two images:
#   target core    netem, record, agent, analyze: no Rerun
#   target viewer  view, replay: core plus rerun-sdk as one extra layer
# BASE_IMAGE is any Debian-like image with python3 3.11 and venv: python:3.11-slim
# where a registry is reachable, or the image docker/base-image.sh builds locally.
#
# Written for the engine's default (legacy) builder: no `# syntax=` line and no
# BuildKit-only features, so a local base image is used without asking a registry.
# That builder walks the stages in file order (`--target core` builds nothing of the
# viewer) and commits every instruction as a layer; on storage drivers without native
# diff (fuse-overlayfs) a commit costs time in proportion to the whole filesystem, so
# instructions on the large stages are kept to a handful.
ARG BASE_IMAGE=python:3.11-slim

# --- the project as a wheel, built on the small base
FROM ${BASE_IMAGE} AS src
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1
COPY docker/wheels/ /wheels/
COPY docker/pip.sh docker/requirements.py pyproject.toml README.md /src/
COPY shoal/ /src/shoal/
COPY agents/ /src/agents/
COPY netem/ /src/netem/
COPY viz/ /src/viz/
COPY fleet/ /src/fleet/
RUN python3 -m venv /opt/shoal && sh /src/pip.sh wheel --quiet --no-deps --wheel-dir /dist /src

# --- the dependencies, installed apart from the source: a code change does not redo them
FROM ${BASE_IMAGE} AS deps
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1
COPY docker/wheels/ /wheels/
COPY docker/pip.sh docker/requirements.py pyproject.toml /build/
RUN python3 -m venv /opt/shoal && python3 /build/requirements.py core > /build/core.txt \
 && sh /build/pip.sh install -r /build/core.txt

FROM deps AS app
COPY --from=src /dist/ /dist/
RUN sh /build/pip.sh install --no-deps /dist/*.whl

# --- what runs: the base, a non-root user, the scenarios; then the venv
FROM ${BASE_IMAGE} AS runtime
RUN useradd --uid 1000 --create-home --shell /usr/sbin/nologin shoal \
 && mkdir -p /runs && chown shoal:shoal /runs
ENV PATH=/opt/shoal/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    VIRTUAL_ENV=/opt/shoal LANG=C.UTF-8 PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 \
    MPLCONFIGDIR=/tmp/matplotlib
WORKDIR /app
COPY scenarios/ /app/scenarios/
USER shoal
ENTRYPOINT ["shoal"]
CMD ["--help"]

FROM runtime AS core
COPY --from=app /opt/shoal/ /opt/shoal/

# --- the viewer: the files that installing the view extra adds to the venv, one layer
FROM app AS app-view
RUN touch /build/before-view && python3 /build/requirements.py view > /build/view.txt \
 && sh /build/pip.sh install -r /build/view.txt \
 && mkdir /overlay && cd / \
 && find opt/shoal -newer /build/before-view \( -type f -o -type l \) > /build/view-files \
 && tar -cf - -T /build/view-files | tar -xf - -C /overlay \
 && echo "view extra: $(wc -l < /build/view-files) files, $(du -sm /overlay | cut -f1) MB"

FROM core AS viewer
COPY --from=app-view /overlay/ /

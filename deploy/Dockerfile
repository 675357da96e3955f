# One image for the API, the workers and the bucket's init step (what runs is the compose service's command).
# Build from the repository root:  docker build -f deploy/Dockerfile .   (compose.yaml does this)
#   BASE_IMAGE  any Debian bookworm with or without Python: python:3.11.11-slim-bookworm by default; the smoke
#               (deploy/compose_smoke.sh) passes a debootstrapped bookworm, whose python3 is 3.11 too.
#   deploy/build-extras/wheels/     optional wheels installed without an index first (the torch CPU wheel and
#                                   its dependencies, e.g. from `pip download torch==2.13.0 -d ...`)
#   deploy/build-extras/menagerie/  optional local Menagerie copy (shadow_hand/); without it the Menagerie
#                                   loader downloads the model here, at build time. Either way the model is in
#                                   the image: nothing is mounted or downloaded when a container starts.
ARG BASE_IMAGE=python:3.11.11-slim-bookworm
FROM ${BASE_IMAGE}
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV DEBIAN_FRONTEND=noninteractive PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONUNBUFFERED=1
# Headless OpenGL for MuJoCo's renderer (Mesa llvmpipe through EGL); Python only where the base has none.
RUN pkgs="libegl1 libgl1 libgl1-mesa-dri ca-certificates"; \
    command -v python3 >/dev/null || pkgs="$pkgs python3 python3-venv"; \
    apt-get update -qq && apt-get install -y -qq --no-install-recommends $pkgs && rm -rf /var/lib/apt/lists/* \
    && python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH VIRTUAL_ENV=/opt/venv MUJOCO_GL=egl
WORKDIR /app
# Dependencies first (a layer that survives source edits): torch from the local wheels when given, else the
# CPU index; then the project's pinned dependencies as pyproject.toml lists them.
COPY deploy/build-extras /tmp/extras
COPY pyproject.toml ./
RUN if ls /tmp/extras/wheels/torch-*.whl >/dev/null 2>&1; then \
        pip install -q --no-index --find-links /tmp/extras/wheels torch==2.13.0; \
    else pip install -q --index-url "$TORCH_INDEX_URL" torch==2.13.0; fi \
    && python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -q -r /tmp/requirements.txt
# The robot model, baked in: the local copy when the context has one, else the Menagerie loader's download.
RUN mkdir -p /opt/menagerie && if [ -d /tmp/extras/menagerie/shadow_hand ]; then \
        cp -r /tmp/extras/menagerie/shadow_hand /opt/menagerie/; \
    else cp -r "$(MENAGERIE_CACHE_DIR=/tmp/menagerie-cache python -m mujoco_menagerie path shadow_hand | tail -n 1)" \
        /opt/menagerie/shadow_hand && rm -rf /tmp/menagerie-cache; fi \
    && rm -rf /tmp/extras
ENV MENAGERIE_ROOT=/opt/menagerie
COPY README.md ./
COPY shared shared
COPY services services
COPY sdk sdk
COPY checkpoints checkpoints
RUN pip install -q --no-deps -e . \
    && python -c "import mujoco_menagerie as m; m.get('shadow_hand').spec('right_hand')"
# Not root: the code stays root-owned and read-only; the user's home is its working folder (MuJoCo's log,
# matplotlib's cache, temporary files).
RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/dexfactory dexfactory
USER 10001:10001
WORKDIR /home/dexfactory
ENV HOME=/home/dexfactory MPLCONFIGDIR=/home/dexfactory/.matplotlib

# One image for the API, the workers and the bucket's init step (what runs is the compose service's command).
# Build from the repository root:  docker build -f deploy/Dockerfile .   (compose.yaml does this)
#   BASE_IMAGE  a Debian bookworm with or without Python: python:3.11.11-slim-bookworm by default; the smoke
#               (deploy/compose_smoke.sh) passes a debootstrapped bookworm, whose python3 is 3.11 too.
#   deploy/build-extras/ (all optional):
#     wheels/                   installed without an index first (the torch CPU wheel and its dependencies,
#                               e.g. `pip download torch==2.13.0 -d wheels`); else torch comes from TORCH_INDEX_URL
#     menagerie/shadow_hand/    a local Menagerie copy; else the Menagerie loader downloads the model here
#     ca-certificates.crt       the CA bundle pip trusts (a network behind a TLS-inspecting proxy)
# Either way the robot model is baked into the image: nothing is mounted or downloaded when a container starts.
ARG BASE_IMAGE=python:3.11.11-slim-bookworm

FROM ${BASE_IMAGE}
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV DEBIAN_FRONTEND=noninteractive PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
# Headless OpenGL for MuJoCo's renderer (Mesa llvmpipe through EGL); Python only where the base has none.
RUN pkgs="libegl1 libgl1 libgl1-mesa-dri ca-certificates"; \
    command -v python3 >/dev/null || pkgs="$pkgs python3 python3-venv"; \
    apt-get update -qq && apt-get install -y -qq --no-install-recommends $pkgs && rm -rf /var/lib/apt/lists/* \
    && python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH VIRTUAL_ENV=/opt/venv MUJOCO_GL=egl MENAGERIE_ROOT=/opt/menagerie
# Dependencies first, in layers that survive source edits: torch from the local wheels when given, else the
# CPU index; then the pinned dependencies and the build backend as pyproject.toml lists them. (One stage on
# purpose: the classic builder takes minutes to checksum a copied virtual environment on every build, while
# these RUN layers are cached by their text; the build extras stay in one layer of the image's history.)
COPY deploy/build-extras /tmp/extras
COPY pyproject.toml /tmp/pyproject.toml
RUN if [ -f /tmp/extras/ca-certificates.crt ]; then export PIP_CERT=/tmp/extras/ca-certificates.crt; fi; \
    if ls /tmp/extras/wheels/torch-*.whl >/dev/null 2>&1; then \
        pip install -q --no-index --find-links /tmp/extras/wheels torch==2.13.0; \
    else pip install -q --index-url "$TORCH_INDEX_URL" torch==2.13.0; fi \
    && python -c "import tomllib; p = tomllib.load(open('/tmp/pyproject.toml', 'rb')); \
print('\n'.join(p['project']['dependencies'] + p['build-system']['requires']))" > /tmp/requirements.txt \
    && pip install -q -r /tmp/requirements.txt
# The robot model, baked in: the local copy when the context has one, else the Menagerie loader's download.
RUN mkdir -p /opt/menagerie && if [ -d /tmp/extras/menagerie/shadow_hand ]; then \
        cp -r /tmp/extras/menagerie/shadow_hand /opt/menagerie/; \
    else cp -r "$(MENAGERIE_CACHE_DIR=/tmp/menagerie-cache python -m mujoco_menagerie path shadow_hand | tail -n 1)" \
        /opt/menagerie/shadow_hand && rm -rf /tmp/menagerie-cache; fi \
    && python -c "import mujoco_menagerie as m; m.get('shadow_hand').spec('right_hand')"
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared shared
COPY services services
COPY sdk sdk
COPY checkpoints checkpoints
# The project itself and its SDK (the `dexfactory` command's server half uses it), editable (checkpoints/ is
# found beside the sources), with no network: the build backend is already in the environment.
RUN pip install -q --no-index --no-build-isolation --no-deps -e ./sdk -e . \
    && python -c "import services.api.main, services.sim_worker.tasks, services.rl_trainer.worker, \
services.bc_trainer.worker" && dexfactory --help >/dev/null
# Not root: the code stays root-owned and read-only; the user's home is its working folder (MuJoCo's log,
# matplotlib's cache, temporary files).
RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/dexfactory dexfactory
USER 10001:10001
WORKDIR /home/dexfactory
ENV HOME=/home/dexfactory MPLCONFIGDIR=/home/dexfactory/.matplotlib

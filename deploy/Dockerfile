# One image for the API and the workers (what runs is the compose service's command).
FROM python:3.11-slim
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends libegl1 libgl1 libgl1-mesa-dri git \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared shared
COPY services services
COPY sdk sdk
COPY checkpoints checkpoints
RUN pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install --no-cache-dir -e .
ENV MUJOCO_GL=egl MENAGERIE_ROOT=/menagerie

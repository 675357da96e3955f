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
ENV MUJOCO_GL=egl
# The robot models from the copy compose mounts at /menagerie when it holds them (docker creates an empty folder
# for a missing one); otherwise the Menagerie loader downloads them.
ENTRYPOINT ["sh", "-c", "if [ -n \"$(ls -A /menagerie 2>/dev/null)\" ]; then export MENAGERIE_ROOT=/menagerie; fi; exec \"$@\"", "sh"]

# The factory in containers: the same topology as `make up` (which runs it as local processes).
#   KEY=$(deploy/gen-env.sh)    # writes deploy/compose.env (random API key and S3 keys); prints the key
#   docker compose --env-file deploy/compose.env up -d --build --scale sim-worker=4
# (Debian's docker-compose 1.29: `docker-compose --env-file deploy/compose.env -f compose.yaml up -d ...`.)
# Nothing has a default secret: compose refuses to start until DEXFACTORY_API_KEYS, DEXFACTORY_S3_ACCESS_KEY,
# DEXFACTORY_S3_SECRET_KEY and the presign key pair are set. Ports are published on 127.0.0.1 only;
# DEXFACTORY_BIND=0.0.0.0 opts in to every interface. The API is on http://127.0.0.1:8000 (DEXFACTORY_API_PORT),
# S3 on :9000 (DEXFACTORY_S3_PORT), MinIO's console on :9001 (DEXFACTORY_S3_CONSOLE_PORT). The robot models are
# baked into the image at build time.
# deploy/compose_smoke.sh (`make compose-smoke`) runs this file for real, with deploy/compose.smoke.yaml on top.

x-factory-env: &factory-env
  DEXFACTORY_STORE_URI: ${DEXFACTORY_STORE_URI:-s3://dexfactory/factory}
  DEXFACTORY_S3_ENDPOINT: minio:9000
  # Presigned URLs are signed for what the client reaches (a laptop: the published port on localhost).
  DEXFACTORY_S3_PUBLIC_ENDPOINT: ${DEXFACTORY_S3_PUBLIC_ENDPOINT:-localhost:9000}
  DEXFACTORY_S3_ACCESS_KEY: ${DEXFACTORY_S3_ACCESS_KEY:?set DEXFACTORY_S3_ACCESS_KEY (deploy/gen-env.sh writes one)}
  DEXFACTORY_S3_SECRET_KEY: ${DEXFACTORY_S3_SECRET_KEY:?set DEXFACTORY_S3_SECRET_KEY (deploy/gen-env.sh writes one)}
  # Presigned URLs are signed with this key, which store-init makes a read-only service account of the bucket.
  DEXFACTORY_S3_PRESIGN_ACCESS_KEY: ${DEXFACTORY_S3_PRESIGN_ACCESS_KEY:?set it (deploy/gen-env.sh writes one)}
  DEXFACTORY_S3_PRESIGN_SECRET_KEY: ${DEXFACTORY_S3_PRESIGN_SECRET_KEY:?set it (deploy/gen-env.sh writes one)}
  DEXFACTORY_REDIS_URL: redis://redis:6379/0
  DEXFACTORY_API_KEYS: ${DEXFACTORY_API_KEYS:?set DEXFACTORY_API_KEYS to a JSON map of key to tenant (deploy/gen-env.sh writes one)}

# A worker is healthy while its RQ worker is registered in Redis: RQ keeps the key alive with the worker's
# heartbeat (renewed by a thread while a job runs, see services/worker.py) and removes it when the worker stops.
# Redis alone, no factory imports: the check stays well inside its timeout on a loaded machine.
x-worker-healthcheck: &worker-healthcheck
  test:
    - CMD
    - python
    - -c
    - "import os, socket, sys, redis;
      r = redis.Redis.from_url(os.environ['DEXFACTORY_REDIS_URL']); me = socket.gethostname().encode();
      sys.exit(0 if any(r.hget(k, 'hostname') == me for k in r.smembers('rq:workers')) else 1)"
  interval: 15s
  timeout: 30s
  retries: 4
  start_period: 300s  # imports and the warm-up (scenes, renderer) before the worker registers

x-factory-image: &factory-image
  build:
    context: .
    dockerfile: deploy/Dockerfile
  image: ${DEXFACTORY_IMAGE:-dexfactory:0.1.0}
  environment: *factory-env
  restart: unless-stopped
  depends_on:
    redis:
      condition: service_healthy
    minio:
      condition: service_healthy
    store-init:
      condition: service_completed_successfully

services:
  redis:
    image: redis:7.4.2-alpine
    command: ["redis-server", "--appendonly", "yes"]  # queues survive a restart; the truth is in the store anyway
    volumes: [redis-data:/data]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  minio:
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${DEXFACTORY_S3_ACCESS_KEY:?set DEXFACTORY_S3_ACCESS_KEY (deploy/gen-env.sh writes one)}
      MINIO_ROOT_PASSWORD: ${DEXFACTORY_S3_SECRET_KEY:?set DEXFACTORY_S3_SECRET_KEY (deploy/gen-env.sh writes one)}
    ports:
      - "${DEXFACTORY_BIND:-127.0.0.1}:${DEXFACTORY_S3_PORT:-9000}:9000"
      - "${DEXFACTORY_BIND:-127.0.0.1}:${DEXFACTORY_S3_CONSOLE_PORT:-9001}:9001"
    volumes: [minio-data:/data]
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      retries: 10

  # Creates the bucket once, before the API and the workers start (they find it there: N workers never race to
  # make it), then exits 0: a one-shot step, so its exit status (not a healthcheck) is what they wait for.
  store-init:
    build:
      context: .
      dockerfile: deploy/Dockerfile
    image: ${DEXFACTORY_IMAGE:-dexfactory:0.1.0}
    environment: *factory-env
    command: ["dexfactory", "store-init"]  # the bucket, and the read-only key presigned URLs are signed with
    depends_on:
      minio:
        condition: service_healthy

  api:
    <<: *factory-image
    command: ["uvicorn", "--factory", "services.api.main:create_app", "--host", "0.0.0.0", "--port", "8000"]
    ports: ["${DEXFACTORY_BIND:-127.0.0.1}:${DEXFACTORY_API_PORT:-8000}:8000"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/readyz')"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 30s

  sim-worker:
    <<: *factory-image
    command: ["python", "-m", "services.sim_worker", "--queue", "sim"]
    healthcheck: *worker-healthcheck
    stop_grace_period: 60s  # a worker finishes its rollout; an unfinished shard is rerun from its seed
    deploy:
      replicas: 2

  rl-worker:
    <<: *factory-image
    command: ["python", "-m", "services.rl_trainer"]
    healthcheck: *worker-healthcheck
    stop_grace_period: 60s

  bc-worker:
    <<: *factory-image
    command: ["python", "-m", "services.bc_trainer"]
    healthcheck: *worker-healthcheck
    stop_grace_period: 60s

volumes:
  redis-data:
  minio-data:

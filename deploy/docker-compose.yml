# The factory in containers: the same topology as `make up` (which runs it as local processes).
#   docker compose -f deploy/docker-compose.yml up --scale sim-worker=4
# The API is on http://localhost:8000 with the key in DEXFACTORY_DEV_API_KEY (default below: change it);
# MinIO's console on http://localhost:9001. Robot models are mounted from ../../shared/menagerie.
name: dexfactory

x-factory-env: &factory-env
  DEXFACTORY_STORE_URI: s3://dexfactory/factory
  DEXFACTORY_S3_ENDPOINT: minio:9000
  DEXFACTORY_S3_PUBLIC_ENDPOINT: localhost:9000  # presigned URLs are signed for what a laptop reaches
  DEXFACTORY_S3_ACCESS_KEY: ${MINIO_ROOT_USER:-minioadmin}
  DEXFACTORY_S3_SECRET_KEY: ${MINIO_ROOT_PASSWORD:-minioadmin}
  DEXFACTORY_REDIS_URL: redis://redis:6379/0
  DEXFACTORY_API_KEYS: '{"${DEXFACTORY_DEV_API_KEY:-dxf-dev-change-me}": "dev"}'

x-factory-image: &factory-image
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: dexfactory:latest
  environment: *factory-env
  restart: unless-stopped
  depends_on:
    redis:
      condition: service_healthy
    minio:
      condition: service_healthy

services:
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]  # queues survive a restart; the truth is in MinIO anyway
    volumes: [redis-data:/data]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  minio:
    image: minio/minio:latest
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-minioadmin}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-minioadmin}
    ports: ["9000:9000", "9001:9001"]
    volumes: [minio-data:/data]
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      retries: 10

  api:
    <<: *factory-image
    command: ["uvicorn", "--factory", "services.api.main:create_app", "--host", "0.0.0.0", "--port", "8000"]
    ports: ["8000:8000"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/readyz')"]
      interval: 10s
      retries: 5

  sim-worker:
    <<: *factory-image
    command: ["python", "-m", "services.sim_worker", "--queue", "sim"]
    volumes: ["../../shared/menagerie:/menagerie:ro"]
    stop_grace_period: 60s  # a worker finishes its rollout; an unfinished shard is rerun from its seed
    deploy:
      replicas: 2

  rl-worker:
    <<: *factory-image
    command: ["python", "-m", "services.rl_trainer"]
    volumes: ["../../shared/menagerie:/menagerie:ro"]
    stop_grace_period: 60s

  bc-worker:
    <<: *factory-image
    command: ["python", "-m", "services.bc_trainer"]
    volumes: ["../../shared/menagerie:/menagerie:ro"]
    stop_grace_period: 60s

volumes:
  redis-data:
  minio-data:

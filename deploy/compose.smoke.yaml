# On top of compose.yaml for deploy/compose_smoke.sh, where no image registry is reachable: Redis from Debian's
# package and moto_server (an S3 endpoint that accepts any credentials) in place of MinIO, both from the
# tools image the smoke builds on its debootstrapped base (deploy/smoke/Dockerfile.tools). The factory
# services keep compose.yaml's definitions and run the dexfactory image the smoke built.
services:
  redis:
    image: ${DEXFACTORY_SMOKE_TOOLS_IMAGE:?the smoke sets it}
    command: ["redis-server", "--appendonly", "yes", "--dir", "/data", "--bind", "0.0.0.0", "--protected-mode", "no"]

  minio:
    image: ${DEXFACTORY_SMOKE_TOOLS_IMAGE:?the smoke sets it}
    command: ["moto_server", "-H", "0.0.0.0", "-p", "9000"]
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:9000/')"]
      interval: 2s
      retries: 30

  store-init:
    # moto has no MinIO admin API to make the presign key a service account with; it accepts any key anyway.
    command: ["dexfactory", "store-init", "--no-presign-user"]

#!/usr/bin/env bash
# Writes an env file for compose.yaml with fresh random secrets: an API key (tenant "default"), the S3
# credentials MinIO is started with and the factory signs in with, and the key presigned URLs are signed with
# (store-init makes it a read-only service account of the bucket). Prints the API key.
#   deploy/gen-env.sh [FILE]        (default deploy/compose.env; an existing file is never overwritten)
#   docker compose --env-file deploy/compose.env up -d --build
set -euo pipefail
out=${1:-$(dirname "$0")/compose.env}
[[ -e $out ]] && { echo "$out exists: remove it first to make new secrets" >&2; exit 1; }
rand() { LC_ALL=C tr -dc 'A-Za-z0-9' </dev/urandom | head -c "$1" || true; }
key=dxf-$(rand 40)
umask 077
cat >"$out" <<ENV
# Made by deploy/gen-env.sh on $(date -u +%Y-%m-%dT%H:%M:%SZ). Keep it private (mode 600, ignored by git).
DEXFACTORY_API_KEYS={"$key": "default"}
DEXFACTORY_S3_ACCESS_KEY=dxf$(rand 17)
DEXFACTORY_S3_SECRET_KEY=$(rand 40)
DEXFACTORY_S3_PRESIGN_ACCESS_KEY=dxfr$(rand 16)
DEXFACTORY_S3_PRESIGN_SECRET_KEY=$(rand 40)
ENV
echo "$key"

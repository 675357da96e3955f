#!/usr/bin/env bash
# Writes an env file for compose.yaml with fresh random secrets: an API key (tenant "default"), the S3
# credentials the factory signs in with, and the key presigned URLs are signed with; and beside it the same two
# keys as a SeaweedFS identities file (`weed ... -s3.config=FILE`; the actions of services/seaweedfs.py): the
# services' identity is Admin of the store's bucket and nothing else, the presign identity may only read the
# datasets' files (DEXFACTORY_STORE_URI's bucket/prefix/datasets/). Prints the API key.
#   deploy/gen-env.sh [FILE]        (default deploy/compose.env; the identities go to FILE less .env plus
#                                    .s3-identities.json; an existing file is never overwritten)
#   docker compose --env-file deploy/compose.env up -d --build
set -euo pipefail
out=${1:-$(dirname "$0")/compose.env}
identities=${out%.env}.s3-identities.json
for file in "$out" "$identities"; do
  [[ -e $file ]] && { echo "$file exists: remove it first to make new secrets" >&2; exit 1; }
done
store=${DEXFACTORY_STORE_URI:-s3://dexfactory/factory}
[[ $store == s3://?* ]] || { echo "DEXFACTORY_STORE_URI must be s3://bucket[/prefix], not $store" >&2; exit 1; }
path=${store#s3://}
bucket=${path%%/*}
prefix=$([[ $path == */* ]] && echo "${path#*/}" || true)
prefix=${prefix#/}
prefix=${prefix%/}
scope=$bucket/${prefix:+$prefix/}datasets/
rand() { LC_ALL=C tr -dc 'A-Za-z0-9' </dev/urandom | head -c "$1" || true; }
key=dxf-$(rand 40)
access=dxf$(rand 17) secret=$(rand 40) presign_access=dxfr$(rand 16) presign_secret=$(rand 40)
umask 077
cat >"$out" <<ENV
# Made by deploy/gen-env.sh on $(date -u +%Y-%m-%dT%H:%M:%SZ). Keep it private (mode 600, ignored by git).
DEXFACTORY_API_KEYS={"$key": "default"}
DEXFACTORY_S3_ACCESS_KEY=$access
DEXFACTORY_S3_SECRET_KEY=$secret
DEXFACTORY_S3_PRESIGN_ACCESS_KEY=$presign_access
DEXFACTORY_S3_PRESIGN_SECRET_KEY=$presign_secret
ENV
cat >"$identities" <<JSON
{
  "identities": [
    {
      "name": "dexfactory",
      "credentials": [{"accessKey": "$access", "secretKey": "$secret"}],
      "actions": ["Admin:$bucket"]
    },
    {
      "name": "dexfactory-presign",
      "credentials": [{"accessKey": "$presign_access", "secretKey": "$presign_secret"}],
      "actions": ["Read:$scope*"]
    }
  ]
}
JSON
echo "$key"

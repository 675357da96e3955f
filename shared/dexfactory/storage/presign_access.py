"""The credentials presigned URLs are signed with: a key that can read the factory's objects and nothing else.

A presigned URL is checked against the permissions of the key that signed it, and the API holds that key
to sign every download it hands out. Were it the store's own key (in compose, MinIO's root), a mistake in
what the API signs, or a leak of the key, would reach everything on the server. The key may read what the
API presigns, the datasets' files (``presign_scope``), and nothing else. ``read_only_policy`` is that as the
IAM policy (the language of AWS and MinIO alike) the signing key gets; ``provision_minio_presigner`` gives it
to a key on a MinIO server, as a service account of the store's user (``dexfactory store-init`` runs it).
SeaweedFS says the same with an identity's actions (``services.seaweedfs.presign_identity``).
"""

from __future__ import annotations

from typing import Any

from dexfactory.storage.s3 import S3Settings

#: The service account's name on the MinIO server (its console lists it).
PRESIGNER_NAME = "dexfactory-presign"


#: What the API presigns: the datasets' files (``dexfactory.datasets.layout.dataset_prefix``), below the store's
#: prefix. The presign key may read there and nowhere else.
PRESIGNED_PREFIX = "datasets/"


def presign_scope(bucket: str, prefix: str = "") -> str:
    """``bucket/prefix/datasets/``: where the objects the presign key may read lie (a store at ``prefix`` in
    ``bucket``)."""
    return "/".join(part for part in (bucket, prefix.strip("/"), PRESIGNED_PREFIX) if part)


def read_only_policy(bucket: str, prefix: str = "") -> dict[str, Any]:
    """An IAM policy allowing ``s3:GetObject`` (GET and HEAD) on the objects under ``presign_scope``: no
    listing, no writes, no other prefix or bucket."""
    resource = f"arn:aws:s3:::{presign_scope(bucket, prefix)}*"
    return {
        "Version": "2012-10-17",
        "Statement": [{"Effect": "Allow", "Action": ["s3:GetObject"], "Resource": [resource]}],
    }


def provision_minio_presigner(store: S3Settings, presign: S3Settings) -> str:
    """Make ``presign``'s key a MinIO service account of ``store``'s user limited to ``read_only_policy``,
    creating it or bringing its secret and policy up to date (so running it again is safe). Returns
    "created" or "updated". Raises ``minio.error.MinioAdminException`` when the server refuses (a server
    without MinIO's admin API answers that way too)."""
    from minio import MinioAdmin
    from minio.credentials.providers import StaticProvider
    from minio.error import MinioAdminException

    admin = MinioAdmin(
        endpoint=store.endpoint,
        credentials=StaticProvider(store.access_key, store.secret_key),
        region=store.region,
        secure=store.secure,
    )
    policy = read_only_policy(store.bucket, store.prefix)
    try:
        admin.get_service_account(presign.access_key)
    except MinioAdminException:
        admin.add_service_account(
            access_key=presign.access_key,
            secret_key=presign.secret_key,
            name=PRESIGNER_NAME,
            description="signs dexfactory's presigned download URLs: read-only, the datasets' files",
            policy=policy,
        )
        return "created"
    admin.update_service_account(access_key=presign.access_key, secret_key=presign.secret_key, policy=policy)
    return "updated"

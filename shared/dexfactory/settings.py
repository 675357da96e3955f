"""Service settings: one pydantic-settings class read from ``DEXFACTORY_*`` environment variables or ``.env``.

The API, the sim workers and the rl worker all read the same settings, so they agree on the object store,
the Redis instance and the limits. ``get_settings()`` is cached per process; tests build ``Settings(...)``
directly and pass it to the app factory.

API keys map a Bearer token to a tenant: ``DEXFACTORY_API_KEYS='{"<key>": "<tenant>"}'`` (JSON), each key
given in clear or as ``sha256:<64 hex>`` of its UTF-8 bytes. Clear keys are hashed as the settings load: only
the hashes are kept (and passed on to child processes), and several keys may name one tenant (rotation).
"""

from __future__ import annotations

import hashlib
import re
from functools import lru_cache
from urllib.parse import urlparse

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from dexfactory.storage.base import ObjectStore
from dexfactory.storage.s3 import S3Settings
from dexfactory.storage.uri import open_store

#: Tenant names become object-key segments (datasets/<tenant>/<dataset_id>/…), so they are key-safe.
TENANT_PATTERN = r"^[a-z0-9][a-z0-9_\-]{0,62}$"
#: An API key as settings keep it: the SHA-256 of the key's UTF-8 bytes.
API_KEY_HASH = re.compile(r"^sha256:[0-9a-f]{64}$")


def hash_api_key(key: str) -> str:
    """``sha256:<hex>`` of a clear API key: the form settings keep and ``DEXFACTORY_API_KEYS`` may give."""
    return "sha256:" + hashlib.sha256(key.encode()).hexdigest()


class Settings(BaseSettings):
    """Where the factory keeps things and how much one request may ask for."""

    model_config = SettingsConfigDict(
        env_prefix="DEXFACTORY_", env_file=".env", extra="ignore", frozen=True, hide_input_in_errors=True
    )  # no input in errors: a bad value must not print the keys beside it

    store_uri: str = Field(".dexfactory/store", description="local folder, file:///path or s3://bucket/prefix")
    s3_endpoint: str | None = Field(None, description="host:port of the S3 server (s3:// store URIs)")
    s3_access_key: str = "minioadmin"
    s3_secret_key: SecretStr = SecretStr("minioadmin")
    s3_secure: bool = False
    s3_region: str = "us-east-1"
    s3_public_endpoint: str | None = Field(None, description="host:port presigned URLs are signed for")
    redis_url: str = "redis://127.0.0.1:6379/0"
    api_keys: dict[str, str] = Field(
        default_factory=dict,
        repr=False,
        description="'sha256:<hex>' of each API key → tenant (clear keys hashed at load)",
    )
    metrics_token: SecretStr | None = Field(None, description="Bearer token GET /metrics needs; none: /metrics is off")
    s3_presign_access_key: str | None = Field(
        None,
        description="credentials presigned URLs are signed with (read-only, scoped to the bucket); none: the store's",
    )
    s3_presign_secret_key: SecretStr | None = None
    max_trajectories: int = Field(100_000, ge=1, description="per job (a spec allows at most 100,000)")
    max_shards_per_job: int = Field(2_000, ge=1, description="bounds the queue entries one POST /jobs makes")
    shard_retries: int = Field(2, ge=0, le=20, description="RQ retries of a failed shard")
    shard_timeout_s: int = Field(3_600, ge=10)
    finalize_timeout_s: int = Field(1_800, ge=10)
    rl_timeout_s: int = Field(7 * 24 * 3_600, ge=60)
    bc_timeout_s: int = Field(
        7 * 24 * 3_600, ge=60, description="RQ's limit on one BC run (a run's own max_wall_s stops it sooner)"
    )
    bc_max_decoded_gb: float = Field(
        16.0, gt=0.0, description="POST /bc-runs refuses a mix whose decoded frames would take more memory (GB)"
    )
    max_bc_runs_per_tenant: int = Field(
        2, ge=1, description="POST /bc-runs answers 429 while a tenant has this many BC runs queued or running"
    )
    max_evaluations_per_tenant: int = Field(
        4, ge=1, description="POST /evaluations answers 429 while a tenant has this many evaluations queued or running"
    )
    max_evaluation_trials: int = Field(
        2_000, ge=1, description="POST /evaluations refuses more trials in all (objects × trials_per_object)"
    )
    evaluation_timeout_s: int = Field(24 * 3_600, ge=60, description="RQ's limit on one closed-loop evaluation")
    max_object_bytes: int = Field(
        64 * 1024**2, ge=1024, description="POST /objects answers 413 for a larger file (bytes)"
    )
    max_object_imports_per_tenant: int = Field(
        4, ge=1, description="POST /objects answers 429 while a tenant has this many objects being imported"
    )
    object_timeout_s: int = Field(1_800, ge=60, description="RQ's limit on one object import")
    presign_expiry_s: int = Field(900, ge=60, le=12 * 3_600, description="lifetime of a presigned URL (at most 12 h)")
    idempotency_ttl_s: int = Field(24 * 3_600, ge=60, description="how long an Idempotency-Key names its job")
    progress_ttl_s: int = Field(7 * 24 * 3_600, ge=60, description="how long Redis keeps a job's live progress")
    max_pending_shards_per_tenant: int = Field(
        2_000, ge=1, description="POST /jobs answers 429 while a tenant has this many shards not yet done"
    )
    max_pending_shards: int = Field(10_000, ge=1, description="the same limit over all tenants")
    busy_retry_after_s: int = Field(30, ge=1, description="the Retry-After of a 429")
    # What one request may cost (a 422 naming the limit) and what one tenant may hold at once (a 429).
    max_body_bytes: int = Field(1024**2, ge=1024, description="request bodies larger than this are a 413")
    max_attempts_per_job: int = Field(
        1_000_000,
        ge=1,
        description="POST /jobs refuses more attempts in all (num_trajectories × max_attempts_per_trajectory)",
    )
    max_training_timesteps: int = Field(5_000_000, ge=64, description="POST /policies refuses a longer training")
    max_training_envs: int = Field(8, ge=1, description="POST /policies refuses more parallel environments (n_envs)")
    max_training_eval_episodes: int = Field(
        20_000,
        ge=1,
        description="POST /policies refuses more evaluation episodes in all (evaluations × eval_shapes + validation)",
    )
    max_active_jobs_per_tenant: int = Field(
        20, ge=1, description="POST /jobs answers 429 while a tenant has this many jobs queued or running"
    )
    max_pending_trajectories_per_tenant: int = Field(
        200_000, ge=1, description="POST /jobs answers 429 past this many of a tenant's trajectories not yet done"
    )
    max_trainings_per_tenant: int = Field(
        2, ge=1, description="POST /policies answers 429 while a tenant has this many trainings queued or running"
    )
    tenant_shard_concurrency: int = Field(
        8,
        ge=1,
        description="at most this many of one tenant's shards are on the sim queue or running at once (the "
        "rest wait their turn, so other tenants' shards interleave): about the number of sim workers",
    )
    sweep_interval_s: float = Field(
        5.0, gt=0.0, description="seconds between the workers' recovery sweeps (lost Redis, killed workers)"
    )
    import_root: str | None = Field(
        None, description="folder POST /datasets/import may read local:<path> sources under; none: local imports off"
    )
    import_max_files: int = Field(2_000, ge=1, description="most files one POST /datasets/import copies")
    import_max_bytes: int = Field(2 * 1024**3, ge=1, description="most bytes one POST /datasets/import copies")
    max_recoveries: int = Field(2, ge=0, le=20, description="resubmissions of a job whose finalize step was lost")

    @field_validator("api_keys", mode="before")
    @classmethod
    def _hashed_keys(cls, keys: object) -> object:
        """Clear keys become their hashes before anything else sees them; hashes stay as they are."""
        if not isinstance(keys, dict):
            return keys
        hashed: dict[object, object] = {}
        for key, tenant in keys.items():
            clear = key.get_secret_value() if isinstance(key, SecretStr) else key
            if not isinstance(clear, str) or not clear.strip():
                raise ValueError("an API key must be a non-empty string")
            hashed[clear if API_KEY_HASH.match(clear) else hash_api_key(clear)] = tenant
        return hashed

    @field_validator("api_keys")
    @classmethod
    def _tenant_names(cls, keys: dict[str, str]) -> dict[str, str]:
        for tenant in keys.values():
            if not re.match(TENANT_PATTERN, tenant):
                raise ValueError(f"tenant {tenant!r}: use lower-case letters, digits, '_' and '-' (max 63)")
        return keys

    @model_validator(mode="after")
    def _presign_key_pair(self) -> Settings:
        if (self.s3_presign_access_key is None) != (self.s3_presign_secret_key is None):
            raise ValueError(
                "set both DEXFACTORY_S3_PRESIGN_ACCESS_KEY and DEXFACTORY_S3_PRESIGN_SECRET_KEY, or neither"
            )
        return self

    def s3_settings(self) -> S3Settings:
        parsed = urlparse(self.store_uri)
        if not self.s3_endpoint:
            raise ValueError("an s3:// store_uri needs DEXFACTORY_S3_ENDPOINT (host:port of the S3 server)")
        return S3Settings(
            endpoint=self.s3_endpoint,
            bucket=parsed.netloc,
            prefix=parsed.path.strip("/"),
            access_key=self.s3_access_key,
            secret_key=self.s3_secret_key.get_secret_value(),
            secure=self.s3_secure,
            region=self.s3_region,
            public_endpoint=self.s3_public_endpoint,
        )

    def presign_s3_settings(self) -> S3Settings | None:
        """The S3 settings presigned URLs are signed with: the store's, with the ``s3_presign_*`` key (read-only,
        scoped to the bucket: ``dexfactory.storage.presign_access``); None where no such key is set or the
        store is not S3 (then the store signs its own)."""
        if self.s3_presign_access_key is None or urlparse(self.store_uri).scheme != "s3":
            return None
        assert self.s3_presign_secret_key is not None  # the pair is checked at load
        secret = self.s3_presign_secret_key.get_secret_value()
        return self.s3_settings().model_copy(update={"access_key": self.s3_presign_access_key, "secret_key": secret})

    def open_store(self) -> ObjectStore:
        """The object store these settings name (a local folder is created if missing). URIs are read by
        ``dexfactory.storage.uri.open_store``; an s3:// one gets the endpoint and credentials of these
        settings rather than the environment's."""
        s3 = self.s3_settings() if urlparse(self.store_uri).scheme == "s3" else None
        return open_store(self.store_uri, s3=s3)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """This process's settings (environment and ``.env`` are read once)."""
    return Settings()

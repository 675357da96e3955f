"""Object keys and path templates: the one place that says where things live in a store.

A store holds ``jobs/<job_id>/…`` (the job record and its shard outputs) and ``datasets/<dataset_id>/…``
(LeRobot v3.0 layout plus our metadata and ``manifest.json``, written last).
"""

from __future__ import annotations

CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)

# LeRobot v3.0 templates, relative to a dataset root.
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
# Ours, beside LeRobot's.
EPISODE_METADATA_PATH = "meta/dexfactory/episodes-{file_index:03d}.parquet"
MANIFEST_PATH = "manifest.json"


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


def dataset_prefix(dataset_id: str) -> str:
    return f"datasets/{dataset_id}/"


JOBS = "jobs/"
JOB_RECORD = "job.json"


def job_prefix(job_id: str) -> str:
    return f"{JOBS}{job_id}/"


def finalizing_key(job_id: str) -> str:
    """Written when the job's finalize step claims it: from then on a cancel is refused."""
    return job_prefix(job_id) + "finalizing.json"


def shard_prefix(job_id: str, shard_index: int) -> str:
    return f"jobs/{job_id}/shards/{shard_index:05d}/"


def shard_record_key(job_id: str, shard_index: int) -> str:
    """Written last: its presence means every other object of the shard is complete."""
    return shard_prefix(job_id, shard_index) + "shard.json"


def shard_data_key(job_id: str, shard_index: int) -> str:
    return shard_prefix(job_id, shard_index) + "data.parquet"


def shard_video_key(job_id: str, shard_index: int, camera: str) -> str:
    return shard_prefix(job_id, shard_index) + f"{image_key(camera)}.mp4"


def chunk_file(file_number: int) -> tuple[int, int]:
    """(chunk_index, file_index) of the n-th file of a kind."""
    return divmod(file_number, CHUNKS_SIZE)


# The services' tenant namespace (services/api). A tenant's datasets live under datasets/<tenant>/<id>/, so
# tenants never collide on dataset ids; small marker objects under tenants/<tenant>/ index what a tenant
# owns, so listing never walks the (large) dataset or job trees.
def tenant_dataset_id(tenant: str, dataset_id: str) -> str:
    """The store-level dataset id (``datasets/<this>/``) of a tenant's dataset."""
    return f"{tenant}/{dataset_id}"


def tenant_prefix(tenant: str, kind: str) -> str:
    """Marker folder of one kind of a tenant's resources: "jobs", "datasets" or "policies"."""
    return f"tenants/{tenant}/{kind}/"


def tenant_marker_key(tenant: str, kind: str, resource_id: str) -> str:
    return tenant_prefix(tenant, kind) + resource_id


#: One marker per job that has not ended: what the recovery sweep (``dexfactory.jobs.lifecycle``) walks.
ACTIVE_JOBS = "active-jobs/"


def active_job_key(job_id: str) -> str:
    return ACTIVE_JOBS + job_id


def idempotency_key_marker(tenant: str, key_sha256: str) -> str:
    """The job an Idempotency-Key named, by the key's SHA-256: replays survive a lost Redis."""
    return tenant_marker_key(tenant, "idempotency", key_sha256)


# A library object's content, by the SHA-256 of its file: what a dataset or a policy names keeps working after
# the object's record is deleted. Its model (and pictures) depend on the physical settings too: ``model_id``.
OBJECT_CONTENT = "object-content/"


def object_source_key(content_sha256: str, file_format: str) -> str:
    return f"{OBJECT_CONTENT}{content_sha256}/source.{file_format}"


def object_model_key(content_sha256: str, model_id: str) -> str:
    return f"{OBJECT_CONTENT}{content_sha256}/{model_id}/model.npz"


def object_pictures_key(content_sha256: str, model_id: str) -> str:
    return f"{OBJECT_CONTENT}{content_sha256}/{model_id}/pictures.png"

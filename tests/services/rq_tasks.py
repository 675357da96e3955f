"""Tasks the worker tests enqueue by dotted path (an RQ worker imports them like the real ones)."""

import time
from typing import Any

from rq import get_current_job
from rq.registry import StartedJobRegistry


def outlive_the_heartbeat_ttl(seconds: float) -> dict[str, Any]:
    """Run past the heartbeat TTL without reporting progress (like a long finalize, a shard's video encode
    or PPO training), then run RQ's abandoned-job cleanup and say whether this job survived it."""
    job = get_current_job()
    assert job is not None
    time.sleep(seconds)
    registry = StartedJobRegistry(job.origin, connection=job.connection)
    registry.cleanup()
    return {"still_started": job.id in registry.get_job_ids()}

"""The sim worker: an RQ worker on the ``sim`` queue that runs a job's shards and finalizes it."""

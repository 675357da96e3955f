"""Generation: a job's shards run through the grasp task and written as dataset shards (``shard``), merged
into the dataset (``finalize``), and the whole job in one process (``embedded``). The embedded default and
the sim worker share this one orchestration; ``dexfactory.datasets`` is the format it writes."""

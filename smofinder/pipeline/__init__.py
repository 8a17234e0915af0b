"""Building and updating an index: the worker, the plan, writing and publishing shards, the writer lock, verification, parallel backends."""

"""The build stage: plan, execute (one shard task), shards (Parquet writing), finalize, executors, pipeline."""

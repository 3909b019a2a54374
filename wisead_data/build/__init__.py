"""The build stage: plan, execute (one shard task), shards (Parquet writing), finalize,
executors and the pipeline that runs them."""

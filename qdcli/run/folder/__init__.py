"""A run's folder and its formats: run.toml, the lock, the Parquet logs, checkpoints, events.log."""

"""Scan upload: validation, the pipeline, identification, observations, change proposals."""

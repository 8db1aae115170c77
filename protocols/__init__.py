"""Wire contracts (no I/O). Bottom layer: imports neither gcs nor sim."""

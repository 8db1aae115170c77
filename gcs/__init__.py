"""fleet-gcs ground station."""

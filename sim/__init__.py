"""Simulated rovers. Must never import gcs."""

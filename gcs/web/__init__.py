"""The web station's page (static/, package data) and what it shows (view.StationView, no I/O)."""

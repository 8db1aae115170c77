"""Session fixtures shared by the process-level tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def fleet_secrets(tmp_path_factory):
    """One `gcs secrets init` per test session (fleets helpers.SECURE_FLEETS, rover hosts
    helpers.SECURE_HOSTS): the directory, for --secrets DIR / [security] secrets_dir (~0.2 s)."""
    from gcs.io.secrets import init_secrets
    from tests.helpers import SECURE_FLEETS, SECURE_HOSTS

    d = tmp_path_factory.mktemp("fleet-secrets") / "secrets"
    init_secrets(d, list(SECURE_FLEETS), SECURE_HOSTS)
    return d

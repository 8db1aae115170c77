"""Session fixtures shared by the process-level tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def fleet_secrets(tmp_path_factory):
    """One `gcs secrets init` per test session (fleet helpers.SECURE_FLEET, rover hosts
    helpers.SECURE_HOSTS): the directory, for --secrets DIR / [security] secrets_dir."""
    from gcs.io.secrets import init_secrets
    from tests.helpers import SECURE_FLEET, SECURE_HOSTS

    d = tmp_path_factory.mktemp("fleet-secrets") / "secrets"
    init_secrets(d, SECURE_FLEET, SECURE_HOSTS)
    return d

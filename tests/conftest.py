"""Session fixtures shared by the process-level tests."""

from __future__ import annotations

import os

import pytest

#: the nice value of an xdist worker while it runs a test outside the serial "fleets" group: the
#: CPU-bound unit tests yield the cores to the fleets' routers, sims and `gcs run` (nice 0), whose
#: wall-clock deadlines then do not depend on how many unit-test workers run beside them (sched
#: autogroup: every worker and child of one `make test` is in one group, where nice counts)
BACKGROUND_NICE = 10


@pytest.fixture(scope="session")
def fleet_secrets(tmp_path_factory):
    """One `gcs secrets init` per test session (fleets helpers.SECURE_FLEETS, rover hosts
    helpers.SECURE_HOSTS): the directory, for --secrets DIR / [security] secrets_dir (~0.2 s)."""
    from gcs.io.secrets import init_secrets
    from tests.helpers import SECURE_FLEETS, SECURE_HOSTS

    d = tmp_path_factory.mktemp("fleet-secrets") / "secrets"
    init_secrets(d, list(SECURE_FLEETS), SECURE_HOSTS)
    return d


def pytest_collection_modifyitems(config, items):
    """Under `make test` (pytest-xdist, --dist loadgroup) every real-process test (marker
    ``integration``: routers, sims, `gcs run`, namespaces) runs on one worker, one at a time, so two
    fleets never compete for the two cores and their wall-clock deadlines; the CPU-bound unit tests
    share the other worker. Without xdist the group mark does nothing. An integration module whose
    processes have no wall-clock outcome names its own group instead (tests/test_wheel.py: build,
    install, then commands judged by exit status and files) and runs beside the fleets."""
    for item in items:
        if item.get_closest_marker("integration") is not None:
            if item.get_closest_marker("xdist_group") is None:
                item.add_marker(pytest.mark.xdist_group("fleets"))
        elif item.get_closest_marker("xdist_group") is None and _uses_module_fixture(item):
            # the tests of a module that share a module-scoped fixture (one closed loop, one batch of
            # worlds) on one worker: split over both, each worker would compute the fixture again
            item.add_marker(pytest.mark.xdist_group(f"module-fixture-{item.module.__name__}"))


def _uses_module_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(fd.scope == "module" for name in item.fixturenames for fd in info.name2fixturedefs.get(name, ()))


def pytest_runtest_setup(item):
    """Under xdist: nice 0 for a test of the "fleets" group, BACKGROUND_NICE for any other (its child
    processes inherit it). Raising a lowered priority needs root (CI runs as root); elsewhere the
    worker keeps the lower one, which only slows that worker's later fleets."""
    if not hasattr(item.config, "workerinput"):
        return
    fleets = any("fleets" in (*m.args, m.kwargs.get("name")) for m in item.iter_markers("xdist_group"))
    want = 0 if fleets else BACKGROUND_NICE
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) != want:
            os.setpriority(os.PRIO_PROCESS, 0, want)
    except (OSError, AttributeError):  # not root (cannot raise it again), or not a Unix
        pass

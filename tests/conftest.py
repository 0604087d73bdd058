import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

# Checks CI advertises: a real browser, node's Foxglove reader, LeRobot. Elsewhere each skips with the reason it could
# not run; under CI=true (as .ci/run runs) a skip means the check did not run, so it fails the run instead.
CI_REQUIRED = (
    "tests/test_leaderboard.py::test_annotation_page_in_headless_chromium",
    "tests/test_foxglove_reader.py::",
    "tests/test_data.py::test_dataset_loads_in_lerobot",
    "tests/test_lerobot_policy.py",
)


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("true", "1")


def _required(nodeid: str) -> bool:
    return any(nodeid.startswith(k) for k in CI_REQUIRED)


def _fail_skip(rep, nodeid: str) -> None:
    reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    rep.outcome = "failed"
    rep.longrepr = f"CI=true: {nodeid} must run in CI but skipped: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if _in_ci() and rep.skipped and not hasattr(rep, "wasxfail") and _required(item.nodeid):
        _fail_skip(rep, item.nodeid)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    """A module that skips as a whole (``pytest.importorskip`` at import) is a skipped collection, not a test."""
    outcome = yield
    rep = outcome.get_result()
    if _in_ci() and rep.skipped and _required(rep.nodeid):
        _fail_skip(rep, rep.nodeid)

"""pytest hooks and fixtures only; the shared builders and helpers are in fixtures.py.

BAKER_REQUIRE_ALL=1 (set by .ci/run) turns every skip into a failure: a test that skips (pytest.skip,
a skipif mark, importorskip, in its body, a fixture or at collection) fails with the skip's reason,
so CI cannot pass while part of the suite did not run (e.g. the report test without Chromium).
"""

import os

import pytest

from fixtures import arrays, grid, write_obj

REQUIRE_ALL = "BAKER_REQUIRE_ALL"


def _require_all():
    return os.environ.get(REQUIRE_ALL, "") not in ("", "0")


def _skip_reason(report):
    """The reason of a skipped report ('Skipped: ' prefix removed), and where it was raised."""
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        path, line, message = longrepr
        where = f" ({path}:{line})" if line is not None else f" ({path})"
    else:
        message, where = str(longrepr), ""
    return message.removeprefix("Skipped: ") + where


def _fail_the_skip(report):
    report.outcome = "failed"
    report.baker_require_all = True
    report.longrepr = (f"skipped: {_skip_reason(report)}\n"
                       f"{REQUIRE_ALL}={os.environ[REQUIRE_ALL]} is set, so a skipped test is a failure "
                       f"(install what it needs, or unset {REQUIRE_ALL} to allow skips)")


@pytest.hookimpl(wrapper=True, tryfirst=True)  # outermost: sees the report as pytest's skipping plugin left it
def pytest_runtest_makereport(item, call):
    report = yield
    if _require_all() and report.skipped and not hasattr(report, "wasxfail"):  # xfail is not a skip
        _fail_the_skip(report)
    return report


@pytest.hookimpl(tryfirst=True)
def pytest_report_teststatus(report, config):
    """A skip in setup (skipif marks, skipping fixtures) counts as FAILED, not as a setup ERROR."""
    if getattr(report, "baker_require_all", False) and report.when != "call":
        return "failed", "F", "FAILED"
    return None


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_make_collect_report(collector):
    report = yield
    if _require_all() and report.skipped:  # a module-level skip / importorskip
        _fail_the_skip(report)
    return report


@pytest.fixture
def grid_obj(tmp_path):
    return write_obj(tmp_path / "grid.obj", *arrays(grid()))

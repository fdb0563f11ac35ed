"""conftest's BAKER_REQUIRE_ALL switch, on small pytest sessions in a subprocess: without it skips
are skips; with BAKER_REQUIRE_ALL=1 every kind of skip is a failure that gives its reason."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent

ITEMS = '''
import pytest

def test_passes():
    pass

def test_skips_in_its_body():
    pytest.skip("the widget is not installed")

@pytest.mark.skipif(True, reason="never on this machine")
def test_skipif_mark():
    pass

def test_importorskip():
    pytest.importorskip("baker_no_such_module_for_the_test")

@pytest.fixture
def needs_a_device():
    pytest.skip("no device for the fixture")

def test_skipping_fixture(needs_a_device):
    pass

@pytest.mark.xfail(reason="a known failure", strict=True)
def test_expected_failure():
    assert False
'''

MODULE = '''
import pytest

pytest.importorskip("baker_no_such_module_for_the_test")

def test_never_collected():
    pass
'''


def session(tmp_path, files, require_all):
    """Run pytest over test files {name: source} beside a copy of tests/conftest.py, with
    BAKER_REQUIRE_ALL unset (None) or set to ``require_all``: (exit status, counts, output)."""
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    shutil.copy(TESTS / "conftest.py", tmp_path / "conftest.py")
    for name, source in files.items():
        (tmp_path / name).write_text(source)
    # CI and BUILD_NUMBER make pytest print whole multi-line messages in the short summary.
    env = {k: v for k, v in os.environ.items() if k not in ("BAKER_REQUIRE_ALL", "CI", "BUILD_NUMBER")}
    env["COLUMNS"] = "1000"  # the short summary lines whole
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(TESTS), env.get("PYTHONPATH")]))
    if require_all is not None:
        env["BAKER_REQUIRE_ALL"] = require_all
    result = subprocess.run([sys.executable, "-m", "pytest", "-rA", "-p", "no:cacheprovider"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    output = result.stdout + result.stderr
    summary = output.strip().splitlines()[-1]
    counts = {word: int(count) for count, word in re.findall(r"(\d+) (passed|failed|skipped|xfailed|errors?)", summary)}
    return result.returncode, counts, output


@pytest.mark.parametrize("value", [None, "0"])
def test_without_the_switch_skips_are_skips(tmp_path, value):
    rc, counts, output = session(tmp_path, {"test_sample.py": ITEMS}, value)
    assert rc == 0, output
    assert counts == {"passed": 1, "skipped": 4, "xfailed": 1}, output


def test_with_the_switch_every_skip_fails_with_its_reason(tmp_path):
    rc, counts, output = session(tmp_path, {"test_sample.py": ITEMS}, "1")
    assert rc == 1, output
    assert counts == {"passed": 1, "failed": 4, "xfailed": 1}, output  # xfail is not a skip
    for name, reason in (("test_skips_in_its_body", "the widget is not installed"),
                         ("test_skipif_mark", "never on this machine"),
                         ("test_importorskip", "could not import 'baker_no_such_module_for_the_test'"),
                         ("test_skipping_fixture", "no device for the fixture")):
        line = next(line for line in output.splitlines() if line.startswith(f"FAILED test_sample.py::{name}"))
        assert reason in line, line
    assert output.count("BAKER_REQUIRE_ALL=1 is set, so a skipped test is a failure") == 4, output


def test_with_the_switch_a_module_level_skip_fails_collection(tmp_path):
    files = {"test_sample.py": MODULE, "test_other.py": "def test_passes():\n    pass\n"}
    rc, counts, output = session(tmp_path, files, None)
    assert rc == 0 and counts == {"passed": 1, "skipped": 1}, output
    rc, counts, output = session(tmp_path, files, "1")
    assert rc != 0 and counts == {"error": 1}, output  # collection errors stop the session
    assert "ERROR collecting test_sample.py" in output
    assert "could not import 'baker_no_such_module_for_the_test'" in output
    assert "BAKER_REQUIRE_ALL=1 is set" in output

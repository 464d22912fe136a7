"""The test suite's own setup: tests that share a module fixture must run in one pytest-xdist
process (tests/conftest.py marks them, `--dist loadgroup` in pyproject.toml honours the marks),
or each process trains that fixture's runs again. pytest-xdist 3.8.0 under pytest 9.2 ignored
the marks without a word (pytest-xdist#1386), so this runs the real conftest hook on a synthetic
suite and checks where its tests ran."""

import re
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

TESTS = Path(__file__).resolve().parent

MODULE = """
import time
import pytest

@pytest.fixture(scope="module")
def tiny_train():  # one of conftest.SHARED_FIXTURES
    return 1

@pytest.mark.parametrize("i", range(6))
def test_shared(tiny_train, i):
    time.sleep(0.1)

@pytest.mark.parametrize("i", range(6))
def test_free(i):
    time.sleep(0.1)
"""


def test_tests_sharing_a_module_fixture_run_in_one_xdist_process(tmp_path):
    shutil.copy(TESTS / "conftest.py", tmp_path / "conftest.py")
    for name in ("test_a.py", "test_b.py"):
        (tmp_path / name).write_text(MODULE)
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-o", "addopts=", "-n", "2",
         "--dist", "loadgroup", "-v", str(tmp_path)],
        cwd=tmp_path, capture_output=True, text=True, timeout=300).stdout
    workers = defaultdict(set)  # (module, test) -> the xdist workers that ran it
    for worker, module, test in re.findall(r"\[(gw\d+)\].*PASSED (test_[ab])\.py::(test_\w+)", out):
        workers[module, test].add(worker)
    passed = re.findall(r"\[gw\d+\].*PASSED test_[ab]\.py::", out)
    assert len(passed) == 24, f"{len(passed)} of the 24 synthetic tests passed:\n{out}"
    # both processes took tests, so the grouping below is not a single process by default
    assert set().union(*workers.values()) == {"gw0", "gw1"}, f"one process ran everything:\n{out}"
    for module in ("test_a", "test_b"):
        assert len(workers[module, "test_shared"]) == 1, (
            f"{module}'s tests sharing the tiny_train fixture ran on "
            f"{sorted(workers[module, 'test_shared'])}: --dist loadgroup did not group them "
            f"(an incompatible pytest / pytest-xdist pair?)\n{out}")

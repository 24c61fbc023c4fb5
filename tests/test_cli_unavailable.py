"""A command whose module cannot import its dependencies is listed as not installed (not dropped, not a crash)."""

from __future__ import annotations

import subprocess
import sys

# `ved_data.push` stands in for a missing third-party package: a None entry makes its import fail.
SCRIPT = """
import sys
sys.modules["ved_data.push"] = None
from ved_data_cli.app import main
main()
"""


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", SCRIPT, *args], capture_output=True, text=True, timeout=300)


def test_help_lists_the_command_with_what_it_needs_and_the_others_still_work():
    listed = _run("--help")
    assert listed.returncode == 0, listed.stderr
    push_line = next(line for line in listed.stdout.splitlines() if " push " in line)
    assert "not installed: needs ved_data.push" in push_line
    assert " view " in listed.stdout and " canonicalize " in listed.stdout


def test_running_it_is_one_clear_error():
    done = _run("push", "some/dataset", "--repo-id", "org/name")
    assert done.returncode == 1
    assert "`ved-data push` is not installed" in done.stderr and "ved_data.push" in done.stderr
    assert "Traceback" not in done.stderr

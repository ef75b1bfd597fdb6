"""Worker processes end when their parent dies, however it dies (``solver/lifeline.py``): a parent
killed with SIGKILL takes its worker with it, through ``PR_SET_PDEATHSIG`` on Linux and the
watchdog thread elsewhere (forced here); a worker whose parent died before it was armed ends at once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

# the worker: arm the lifeline, say how, then wait to be ended ("no-prctl": prctl refuses the call,
# as where there is none, so the watchdog thread arms instead)
WORKER = """
import sys, time
sys.path[:0] = [sys.argv[1]]
from solver import lifeline
if sys.argv[2] == "no-prctl":
    lifeline.PR_SET_PDEATHSIG = 0x7fff  # an option prctl does not know: it returns -1
print(lifeline.die_with_parent(), flush=True)
time.sleep(600)
"""

# the parent: start the worker with its pid in the environment (``lifeline.child_env``), report both
PARENT = """
import os, subprocess, sys, time
sys.path[:0] = [sys.argv[1]]
from solver import lifeline
w = subprocess.Popen([sys.executable, "-c", sys.argv[3], sys.argv[1], sys.argv[2]], stdout=subprocess.PIPE, text=True,
                     env=lifeline.child_env(dict(os.environ)))
print(w.pid, w.stdout.readline().strip(), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.is_file() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")


@pytest.mark.skipif(os.name != "posix", reason="a parent's death is not visible to a Windows child")
@pytest.mark.parametrize(("platform", "how"), [
    pytest.param("native", "prctl", marks=pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux")),
    ("no-prctl", "watchdog"),
])
def test_a_worker_ends_when_its_parent_is_killed(platform, how):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(REPO), platform, WORKER], stdout=subprocess.PIPE,
                              text=True)
    worker = 0
    try:
        pid, armed = parent.stdout.readline().split()
        worker = int(pid)
        assert armed == how
        assert _alive(worker)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        t = time.monotonic()
        while _alive(worker) and time.monotonic() - t < 10:
            time.sleep(0.05)
        assert not _alive(worker), "the worker outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if worker and _alive(worker):
            os.kill(worker, signal.SIGKILL)


@pytest.mark.skipif(os.name != "posix", reason="POSIX")
def test_a_worker_whose_parent_is_already_gone_ends_at_once():
    """``CWF_PARENT_PID`` names a process that is not its parent (it died before the worker armed)."""
    env = {**os.environ, "CWF_PARENT_PID": "1" if os.getpid() != 1 else "2"}
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-c", WORKER, str(REPO), "native"], env=env, capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == -signal.SIGTERM and time.monotonic() - t < 20, (r.returncode, r.stderr)

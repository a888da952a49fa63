"""The post-shot analysis process: it does not outlive a daemon killed with -9."""

from __future__ import annotations

import os
import subprocess
import sys
import time

DAEMON = """
import os, signal, sys, time
from fieldrig.live.offline import ProcessAnalyzer
if __name__ == "__main__":
    analyzer = ProcessAnalyzer()
    deadline = time.monotonic() + 60
    while not analyzer._pool._processes and time.monotonic() < deadline:
        time.sleep(0.05)
    print(*analyzer._pool._processes, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers: look at its state.
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().rsplit(")", 1)[1].split()[0] != "Z"


def test_the_analysis_process_ends_when_the_daemon_is_killed(tmp_path):
    script = tmp_path / "daemon.py"
    script.write_text(DAEMON)
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    workers = [int(pid) for pid in run.stdout.split()]
    assert workers, run.stderr
    deadline = time.monotonic() + 20
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in workers)

"""The worker pools (cdr.workers): `map_unordered` does every item once, the caller's process
taking items while the pool's server imports the preload module, and a job's error in the
caller stops the pool and reaches the caller as it is. Each case runs in a fresh interpreter:
a process keeps its pool server, so only a first pool starts slowly."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

#: the preload module: its import takes a second (the generator's takes about 0.65 s)
SLOW_IMPORT = '''
import os, time

time.sleep(1.0)


def job(item):
    if item == int(os.environ.get("FAIL_IN_CALLER", "-1")) and \\
            os.getpid() == int(os.environ["CALLER_PID"]):
        raise ValueError(f"item {item} failed")
    time.sleep(0.05)
    return item, os.getpid()
'''

MAIN = '''
import json, os, sys

from cdr.workers import map_unordered
import slow_import

if __name__ == "__main__":
    os.environ["CALLER_PID"] = str(os.getpid())
    done = list(map_unordered(slow_import.job, range(40), 2, "slow_import"))
    print(json.dumps({"caller": os.getpid(), "done": done}))
'''


def run(tmp_path: Path, **env) -> subprocess.CompletedProcess:
    (tmp_path / "slow_import.py").write_text(SLOW_IMPORT)
    (tmp_path / "main.py").write_text(MAIN)
    return subprocess.run([sys.executable, str(tmp_path / "main.py")], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path, env={**os.environ, **env})


def test_every_item_once_and_the_caller_works_while_the_pool_starts(tmp_path):
    proc = run(tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    items = [item for item, _ in out["done"]]
    assert sorted(items) == list(range(40))
    by_caller = {item for item, pid in out["done"] if pid == out["caller"]}
    workers = {pid for _, pid in out["done"]} - {out["caller"]}
    # a second's import against 0.05 s items: the caller takes the first ones meanwhile,
    # the two workers the rest
    assert 0 in by_caller and 3 <= len(by_caller) < 40, sorted(by_caller)
    assert len(workers) == 2


def test_a_job_s_error_in_the_caller_stops_the_pool_and_is_raised(tmp_path):
    proc = run(tmp_path, FAIL_IN_CALLER="2")
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1] == "ValueError: item 2 failed"
    assert proc.stdout == ""

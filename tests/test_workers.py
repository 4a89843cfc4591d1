"""The worker pools (cdr.workers): `map_unordered` does every item once; the caller's process
takes items while the pool's server imports the preload module, the workers wait for its
first item, and a job's error in the caller stops the pool and reaches the caller as it is.
Each case runs in a fresh interpreter: a process keeps its pool server, so only a first pool
starts slowly."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

#: the preload module: its import takes half a second (the generator's about 0.65 s)
SLOW_IMPORT = '''
import os, time

time.sleep(0.5)


def job(item):
    if item == int(os.environ.get("FAIL_IN_CALLER", "-1")) and \\
            os.getpid() == int(os.environ["CALLER_PID"]):
        raise ValueError(f"item {item} failed")
    started = time.time()
    # item 0 as long as asked: a first frame that compiles the generator's kernels
    time.sleep(float(os.environ.get("FIRST_ITEM_S", "0.02")) if item == 0 else 0.02)
    return item, os.getpid(), started, time.time()
'''

MAIN = '''
import json, os, sys

from cdr.workers import map_unordered
import slow_import

if __name__ == "__main__":
    os.environ["CALLER_PID"] = str(os.getpid())
    done = list(map_unordered(slow_import.job, range(100), 2, "slow_import"))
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
    items = [item for item, *_ in out["done"]]
    assert sorted(items) == list(range(100))
    by_caller = {item for item, pid, *_ in out["done"] if pid == out["caller"]}
    workers = {pid for _, pid, *_ in out["done"]} - {out["caller"]}
    # half a second's import against 0.02 s items: the caller takes the first ones
    # meanwhile, the two workers the rest
    assert 0 in by_caller and 3 <= len(by_caller) < 100, sorted(by_caller)
    assert len(workers) == 2


def test_the_workers_start_after_the_caller_s_first_item(tmp_path):
    # what a first item compiles and caches, the workers load: a slow first item (1.5 s,
    # against the pool's 0.5 s start) holds them back until it is done
    proc = run(tmp_path, FIRST_ITEM_S="1.5")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    first = next(row for row in out["done"] if row[0] == 0)
    assert first[1] == out["caller"] and first[3] - first[2] >= 1.5
    by_workers = [row for row in out["done"] if row[1] != out["caller"]]
    assert by_workers and min(started for *_, started, _ in by_workers) >= first[3]


def test_a_job_s_error_in_the_caller_stops_the_pool_and_is_raised(tmp_path):
    proc = run(tmp_path, FAIL_IN_CALLER="2")
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1] == "ValueError: item 2 failed"
    assert proc.stdout == ""

"""dpsac.device: pinning a process to its cores, as a sweep's runs, the benchmark's workers and the agents' do."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# the child pins itself, then reads its own affinity and that of a thread it starts after (Linux's is a thread's)
CHILD = """
import json, os, sys, threading
from dpsac.device import pin_to_cores
pin_to_cores(json.loads(sys.argv[1]))
seen = []
thread = threading.Thread(target=lambda: seen.append(sorted(os.sched_getaffinity(0))))
thread.start()
thread.join()
print(json.dumps([sorted(os.sched_getaffinity(0)), seen[0]]))
"""


def affinity_of_a_child(cores: list[int] | None) -> list[list[int]]:
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(cores)], capture_output=True, text=True, check=True, timeout=60
    )
    got: list[list[int]] = json.loads(proc.stdout)
    return got


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux's: no sched_setaffinity here")
def test_a_process_pinned_to_one_core_runs_there_and_so_do_the_threads_it_starts() -> None:
    usable = sorted(os.sched_getaffinity(0))
    core = usable[-1]  # the last usable core: the first is where configure_threads(1) would put it anyway
    assert affinity_of_a_child([core]) == [[core], [core]]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux's: no sched_setaffinity here")
def test_no_cores_given_leaves_the_process_where_it_was() -> None:
    usable = sorted(os.sched_getaffinity(0))
    assert affinity_of_a_child(None) == [usable, usable]
    assert affinity_of_a_child([]) == [usable, usable]

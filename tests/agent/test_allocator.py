"""The allocator setting keeps freed arrays' pages for reuse (agent.allocator)."""

import platform
import subprocess
import sys

import pytest

# Allocates and frees pairs of 4 MB arrays (as φ's steps do: each result beside its input);
# prints whether the setting took and the page faults it cost.
PROGRAM = """
import resource, sys
import numpy as np
from agent.allocator import keep_freed_memory
took = keep_freed_memory() if sys.argv[1] == "on" else None
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
def pair():
    a = np.ones(1 << 19)
    b = a * 2.0
    return float(b[0])
pair()
start = faults()
for _ in range(20):
    pair()
print(took, faults() - start)
"""


def _run(setting: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", PROGRAM, setting], check=True, capture_output=True,
                         text=True).stdout.split()
    return out[0], int(out[1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_freed_arrays_are_reused_instead_of_faulted_in_again():
    took, faults_on = _run("on")
    _, faults_off = _run("off")
    assert took == "True"
    # Each 4 MB array is 1024 pages: without the setting, glibc gives freed memory back to the
    # system and at least one array of each new pair faults in again.
    assert faults_off > 20 * 1024 * 0.9
    assert faults_on < faults_off / 10

"""keep_freed_memory: the allocator keeps freed blocks, so steady work stops page-faulting."""

import platform
import subprocess
import sys

import pytest

import jaxfault

GLIBC = platform.libc_ver()[0] == "glibc"

# Minor page faults of five simulated sweeps after two warm-up sweeps, in a fresh process, and
# a hash of the sweeps.
_FAULTS = """
import hashlib, resource, sys
import jaxfault
from jaxfault.sim import simulate_scan
if sys.argv[1] == "keep":
    assert jaxfault.keep_freed_memory()
simulate_scan(0, "urban"), simulate_scan(1, "urban")
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
digest = hashlib.sha256()
for seed in range(2, 7):
    cloud = simulate_scan(seed, "urban")
    for field in (cloud.xyz, cloud.intensity, cloud.ring, cloud.time):
        digest.update(field.tobytes())
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before, digest.hexdigest())
"""


def _faults(mode: str) -> tuple[int, str]:
    out = subprocess.run(
        [sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True
    )
    faults, digest = out.stdout.split()[-2:]
    return int(faults), digest


@pytest.mark.skipif(not GLIBC, reason="mallopt is glibc's")
def test_keep_freed_memory_stops_the_page_faults_of_steady_work_and_changes_no_result():
    (plain, plain_digest), (kept, kept_digest) = _faults("plain"), _faults("keep")
    assert plain_digest == kept_digest
    assert plain > 5_000  # what the simulator's temporaries cost without it (about 28,000)
    assert kept < plain / 10


def test_keep_freed_memory_says_whether_it_took():
    assert jaxfault.keep_freed_memory() is GLIBC

"""keep_freed_memory: the allocator keeps freed blocks, so steady work stops page-faulting."""

import subprocess
import sys

import pytest

import jaxfault

# Minor page faults of five simulated sweeps after two warm-up sweeps, in a fresh process.
_FAULTS = """
import resource, sys
import jaxfault
from jaxfault.sim import simulate_scan
if sys.argv[1] == "keep":
    assert jaxfault.keep_freed_memory()
simulate_scan(0, "urban"), simulate_scan(1, "urban")
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for seed in range(2, 7):
    simulate_scan(seed, "urban")
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    out = subprocess.run(
        [sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True
    )
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_keep_freed_memory_stops_the_page_faults_of_steady_work():
    plain, kept = _faults("plain"), _faults("keep")
    assert plain > 5_000  # what the simulator's temporaries cost without it
    assert kept < plain / 10


def test_keep_freed_memory_says_whether_it_took():
    assert jaxfault.keep_freed_memory() is sys.platform.startswith("linux")

"""Worker pools stop with their owner (:func:`jaxfault.pool.spawn_pool`): SIGTERM to a dataset
build or a local fleet audit terminates its workers, and workers whose parent is killed
outright exit by themselves."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BUILD = (
    "import sys; from jaxfault.data import DataConfig, build_dataset; "
    "build_dataset(sys.argv[1], DataConfig(num_scans=400, n_input=64, scans_per_shard=1), "
    "workers=2, progress=False)"
)
AUDIT = (
    "import sys; from jaxfault import DEFAULT_MODEL; from jaxfault.audit.runner import run_audit; "
    "from jaxfault.audit.worker import AuditSettings; "
    "run_audit([f'sim:{s}:400' for s in range(4)], sys.argv[1], AuditSettings(str(DEFAULT_MODEL)), "
    "workers=2, progress=False, report=False)"
)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize(
    "code, signum, returncode",
    [
        (BUILD, signal.SIGTERM, 128 + signal.SIGTERM),
        (BUILD, signal.SIGKILL, -signal.SIGKILL),
        (AUDIT, signal.SIGTERM, 128 + signal.SIGTERM),
        (AUDIT, signal.SIGKILL, -signal.SIGKILL),
    ],
    ids=["build-sigterm", "build-sigkill", "audit-sigterm", "audit-sigkill"],
)
def test_a_stopped_pool_leaves_no_worker(tmp_path, code, signum, returncode):
    # SIGTERM: the owner terminates its workers; SIGKILL: each worker sees its parent gone.
    owner = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "out")])
    try:
        deadline = time.monotonic() + 60
        workers = set()
        while len(workers) < 2 and time.monotonic() < deadline and owner.poll() is None:
            time.sleep(0.2)
            workers = {p for p in _children(owner.pid) if b"spawn_main" in _cmdline(p)}
        assert len(workers) >= 2, "no workers started"
        descendants = _children(owner.pid)  # the workers and multiprocessing's helpers
        owner.send_signal(signum)
        assert owner.wait(timeout=30) == returncode
        deadline = time.monotonic() + 10
        while any(map(_alive, descendants)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not [p for p in descendants if _alive(p)]
    finally:
        owner.kill()
        owner.wait()


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _children(pid: int) -> set[int]:
    """Live (not zombie) child processes of `pid`, from /proc."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            # "pid (comm) state ppid ...": comm may hold spaces, so split after its ")".
            state, ppid = stat.read_text().rsplit(")", 1)[1].split()[:2]
        except (OSError, IndexError, ValueError):
            continue
        if int(ppid) == pid and state != "Z":
            found.add(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False

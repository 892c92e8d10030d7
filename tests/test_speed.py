"""benchmarks/speed.py: the comparison against the last record (the timing itself is not
tested: speed is measured by the script, never asserted in tests)."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _speed():
    spec = importlib.util.spec_from_file_location("speed", ROOT / "benchmarks" / "speed.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _record(rate, sim, gcn3d, observe):
    return {
        "machine": "x86_64, 2 CPUs, cpu",
        "matmul_gflops": rate,
        "sim_sweeps_per_s": sim,
        "gcn3d_s": gcn3d,
        "knn_ms": 17.0,
        "knn_ratio": 1.2,
        "observe_ms": {"vlp16 (19,710 points), field": [observe, 2 * observe]},
    }


def _flags(lines):
    return {line.split("  ")[0] for line in lines if line.endswith("SLOWER")}


def test_compare_flags_what_got_slower_on_an_equal_machine():
    speed = _speed()
    last = _record(150.0, 14.0, 0.13, 20.0)
    same = speed.compare(_record(150.0, 14.0, 0.13, 20.0), last)
    assert not _flags(same) and len(same) == 1 + len(speed.FIGURES) + 2
    slower = _flags(speed.compare(_record(150.0, 10.0, 0.2, 30.0), last))
    assert slower == {
        "sim_sweeps_per_s",
        "gcn3d_s",
        "observe median ms: vlp16 (19,710 points), field",
        "observe p95 ms: vlp16 (19,710 points), field",
    }


def test_compare_scales_by_the_machines_matmul_rate():
    speed = _speed()
    last = _record(100.0, 14.0, 0.13, 20.0)
    # A machine 1.5 x quicker that gives the same figures has lost speed.
    assert "gcn3d_s" in _flags(speed.compare(_record(150.0, 14.0, 0.13, 20.0), last))
    # A machine 1.5 x slower whose figures are 1.3 x worse has not.
    slower_machine = speed.compare(_record(66.7, 14.0 / 1.3, 0.13 * 1.3, 26.0), last)
    assert not _flags(slower_machine)


def test_last_record_is_the_newest_of_the_same_machine(tmp_path):
    speed = _speed()
    path = tmp_path / "speed.jsonl"
    assert speed.last_record(path, "x86_64, 2 CPUs, cpu") is None
    rows = [
        dict(_record(100.0, 1.0, 1.0, 1.0), date="a"),
        dict(_record(100.0, 2.0, 1.0, 1.0), date="b", machine="other"),
        dict(_record(100.0, 3.0, 1.0, 1.0), date="c"),
    ]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert speed.last_record(path, "x86_64, 2 CPUs, cpu")["date"] == "c"
    assert speed.last_record(path, "other")["date"] == "b"
    assert speed.last_record(path, "gpu") is None

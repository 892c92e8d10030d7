"""Pictures: ``check --plot`` on real sweeps (with their ring field, without one, against a rig)
and the audit's ``report.html`` on small hand-built tables. A picture is checked for what a
user gets (a PNG of a sensible size, the marks the occupancy stage found, one timeline per
recording, a page that needs nothing from a network), not pixel by pixel."""

import base64
import json
import struct
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from jaxfault import check
from jaxfault.audit.report import write_report
from jaxfault.geometry import azimuth
from jaxfault.grid import RingCells
from jaxfault.io import PointCloud, read_points, write_points
from jaxfault.predict import load_predictor
from jaxfault.rig import Rig

SHIPPED = Path(__file__).resolve().parents[1] / "pretrained" / "default"
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def shipped():
    return load_predictor(SHIPPED)


@pytest.fixture
def cli(shipped, monkeypatch):
    """``python -m jaxfault.check`` as a user runs it, the shipped model loaded once for the
    module (each load compiles it again: seconds on this machine)."""
    monkeypatch.setattr("jaxfault.predict.load_predictor", lambda path: shipped)
    return check.main


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG file, from its IHDR chunk; AssertionError unless it is one."""
    data = path.read_bytes()
    assert data[:8] == PNG and data[12:16] == b"IHDR", path
    return struct.unpack(">II", data[16:24])


def test_occupancy_is_the_share_of_slots_returned():
    # 8 firings a turn over 2 sectors: 4 slots per cell.
    counts = np.array([[2.0, 4.0], [0.0, 6.0]])
    zeros = np.zeros_like(counts)
    cells = RingCells(counts, zeros, zeros, zeros, firings=8, n_rings=2)
    np.testing.assert_allclose(cells.occupancy(), [[0.5, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(cells.occupancy(3), [[0.5, 1.0], [0.0, 1.0], [0.0, 0.0]])
    unknown = RingCells(counts, zeros, zeros, zeros, firings=0, n_rings=2)
    np.testing.assert_array_equal(unknown.occupancy(), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="more than 1"):
        cells.occupancy(1)


def test_plot_real_sweeps_with_and_without_their_ring_field(cli, realdata, tmp_path, capsys):
    """One picture per file (OUT-<name>.png): a VLP-16 with its ring field, and a KITTI sweep
    that has none (its rings from the point order)."""
    out = tmp_path / "sweep.png"
    files = [realdata / "vlp16.npz", realdata / "kitti_hdl64e.bin"]
    assert cli(["--plot", str(out), *map(str, files)]) == 0
    text = capsys.readouterr().out
    for name in ("vlp16", "kitti_hdl64e"):
        picture = tmp_path / f"sweep-{name}.png"
        width, height = _png_size(picture)
        assert width >= 1200 and height >= 500, (name, width, height)
        assert picture.stat().st_size > 30_000  # a drawing, not an empty canvas
        assert f"picture: {picture}" in text
    assert not out.exists() and not list(tmp_path.glob("*.tmp"))


def test_plot_against_a_rig_marks_the_dead_ring_and_the_blocked_sector(
    cli, shipped, realdata, tmp_path, capsys
):
    """A rig learnt from the real VLP-16 sweep; a copy of it with a laser dead and 90-130
    degrees blocked. The check names both (the occupancy stage against the rig's baseline),
    with the ring field and without it (numbered by the rig's layout), and draws them."""
    cloud = read_points(realdata / "vlp16.npz")
    rig_path = tmp_path / "rig.json"
    Rig.learn([cloud], shipped.data).save(rig_path)
    degrees = np.degrees(azimuth(cloud.xyz.astype(np.float64)))
    faulted = tmp_path / "faulted.npz"
    write_points(faulted, cloud.select(~((degrees >= 90) & (degrees < 130)) & (cloud.ring != 9)))
    for drop in ([], ["--drop-ring"]):
        out = tmp_path / f"rig{len(drop)}.png"
        argv = ["--rig", str(rig_path), "--plot", str(out), "--json", *drop, str(faulted)]
        assert cli(argv) == 0
        row = json.loads(capsys.readouterr().out)
        marks = row["against_rig"]
        assert 9 in marks["dead_rings"], row
        assert marks["azimuth_deg"] == [[90.0, 130.0]] and not marks["whole_sweep"], row
        assert row["plot"] == str(out) and _png_size(out)[0] >= 1200
    # The rig's own reference: nothing missing.
    row = check.check_file(shipped, realdata / "vlp16.npz", rig=Rig.load(rig_path))
    assert row["against_rig"]["dead_rings"] == [] and row["against_rig"]["azimuth_deg"] == []
    assert "against the rig: nothing missing" in check._text(row)


def test_a_sweep_that_is_not_judged_still_gets_its_picture(shipped, realdata, tmp_path):
    """Noise has no rings to recover; a KITTI sweep numbered by a VLP-16's rig has rings
    nobody can trust. Both were read, so both are drawn, their title saying why they are not
    judged; an unreadable file gets no picture."""
    noise = tmp_path / "noise.npy"
    rng = np.random.default_rng(0)
    write_points(noise, PointCloud((rng.normal(size=(4000, 3)) * 10).astype(np.float32)))
    rig = Rig.learn([read_points(realdata / "vlp16.npz")], shipped.data)
    for path, against in ((noise, None), (realdata / "kitti_hdl64e.bin", rig)):
        out = tmp_path / f"{path.stem}.png"
        row = check.check_file(shipped, path, rig=against, plot=out)
        assert row["verdict"] == "not judged" and row["plot"] == str(out), row
        assert _png_size(out)[0] >= 1200
    broken = tmp_path / "broken.bin"
    broken.write_bytes(b"\x00" * 7)
    row = check.check_file(shipped, broken, plot=tmp_path / "broken.png")
    assert row["verdict"] == "unreadable" and "plot" not in row
    assert not (tmp_path / "broken.png").exists()


def test_plot_names_are_refused_in_one_line_when_two_files_share_one(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    names = [str(a / "x.npz"), str(b / "x.pcd.bin")]
    assert check.plot_paths(tmp_path / "o.png", names[:1]) == [tmp_path / "o.png"]
    assert check.main(["--plot", str(tmp_path / "o.png"), *names]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --plot:") and "\n" not in err and "o-x.png" in err


def test_pictures_choose_no_backend_and_check_help_imports_no_matplotlib(tmp_path):
    code = """
import sys
import numpy as np
from jaxfault.plots import save_png, sweep_figure, timeline_figure
xyz = np.random.default_rng(0).normal(size=(500, 3)) * 10
grid = np.linspace(0, 1, 16 * 36).reshape(16, 36)
save_png(sweep_figure(grid, xyz, title="t", dead_rings=[3], azimuth_deg=[[350, 10]],
                      mask=grid < 0.1, model_grid=grid[:8]), sys.argv[1] + "/s.png")
save_png(timeline_figure(np.arange(5.0), [0.1, np.nan, 0.95, 0.9, 0.2], ["OK"] * 2 + ["ERROR"] * 3,
                         episodes=[{"start": 2, "end": 3, "class": "global_occlusion"}],
                         c_thresh=0.9), sys.argv[1] + "/t.png")
assert "matplotlib.pyplot" not in sys.modules
"""
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, timeout=120)
    for name in ("s.png", "t.png"):
        assert _png_size(tmp_path / name)[0] > 300
    done = subprocess.run(
        [sys.executable, "-c", _HELP], capture_output=True, text=True, timeout=60, check=True
    )
    assert done.stdout.splitlines()[-1] == "imported: []", done.stdout


_HELP = """
import runpy, sys
sys.argv = ["check", "--help"]
try:
    runpy.run_module("jaxfault.check", run_name="__main__")
except SystemExit:
    pass
print("imported:", sorted(m for m in ("matplotlib", "jax", "pyarrow") if m in sys.modules))
"""


# --- report.html ------------------------------------------------------------------------------


def _tables():
    """Two recordings: a drive with a partial occlusion concluded over frames 40-69, and a
    recording that could not be read (one row with its error)."""
    n, t0 = 100, 1_700_000_000.0
    frame = np.arange(n)
    fault = (frame >= 40) & (frame < 70)
    c = np.where(fault, 0.96, 0.04)
    c[7] = np.nan  # the model did not run on frame 7
    level = np.where(fault, "ERROR", "OK").tolist()
    p = np.stack([1 - c, 0.01 * c, 0.01 * c, 0.98 * c], axis=1)
    drive = {
        "recording": ["drive.bag"] * n,
        "frame": frame.tolist(),
        "timestamp": (t0 + 0.1 * frame).tolist(),
        "level": level,
        **{
            f"p_{k}": p[:, i].tolist()
            for i, k in enumerate(
                ("normal", "channel_failure", "global_occlusion", "partial_occlusion")
            )
        },  # fmt: skip
        "c_model": c.tolist(),
        "fault_class": np.where(fault, "partial_occlusion", None).tolist(),
        "fault_location": np.where(fault, "azimuth 90-130 deg", None).tolist(),
        "ring_source": ["field"] * n,
        "latency_ms": [21.0] * n,
        "error": [None] * n,
    }
    broken = {k: [None] for k in drive} | {
        "recording": ["broken <1>.pcap"],
        "frame": [0],
        "c_model": [float("nan")],
        "error": ["a truncated pcap: 7 bytes of a packet header"],
    }
    frames = pa.table({k: drive[k] + broken[k] for k in drive})
    episodes = pa.table({
        "recording": ["drive.bag"], "start_frame": [40], "end_frame": [69],
        "start_time": [t0 + 4.0], "end_time": [t0 + 6.9], "class": ["partial_occlusion"],
        "location": ["azimuth 90-130 deg"], "peak_c_model": [0.96],
    })  # fmt: skip
    grid = np.full((16, 36), 0.92)
    grid[:, 9:13] = 0.0
    summary = {
        "engine": "local",
        "totals": {"recordings": 2, "frames": n, "levels": {"OK": 70, "ERROR": 30}},
        "recordings": [
            {"recording": "drive.bag", "worst_frame": 41, "worst_grid": grid.tolist(),
             "worst_location": {"kind": "sectors", "rings": [], "azimuth_deg": [[90.0, 130.0]]}},
            {"recording": "broken <1>.pcap", "error": "a truncated pcap"},
        ],
    }  # fmt: skip
    return frames, episodes, summary


class _Page(HTMLParser):
    """Every start tag with its attributes, and the sections' recordings."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.section: str | None = None
        self.timelines: dict[str, int] = {}
        self.grids: dict[str, int] = {}
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.tags.append((tag, attrs))
        self.ids.add(attrs.get("id"))
        classes = (attrs.get("class") or "").split()
        if tag == "section" and "recording" in classes:
            self.section = attrs["data-recording"]
        if tag == "figure" and "timeline" in classes:
            self.timelines[self.section] = self.timelines.get(self.section, 0) + 1
        if tag == "figure" and "worst-grid" in classes:
            self.grids[self.section] = self.grids.get(self.section, 0) + 1


def test_report_holds_one_timeline_per_recording_and_opens_offline(tmp_path):
    frames, episodes, summary = _tables()
    path = write_report(tmp_path / "audit", frames, episodes, summary)
    assert path == tmp_path / "audit" / "report.html"
    text = path.read_text(encoding="utf-8")
    page = _Page()
    page.feed(text)
    page.close()
    # One timeline per recording, in a section of its own; the worst grid where one was given.
    assert page.timelines == {"drive.bag": 1, "broken <1>.pcap": 1}
    assert page.grids == {"drive.bag": 1}
    assert "could not be read: a truncated pcap: 7 bytes of a packet header" in text
    assert "broken &lt;1&gt;.pcap" in text  # names are escaped
    # Self-contained: no script, no stylesheet or frame to fetch, every picture inline, every
    # link an anchor of the page itself.
    assert {tag for tag, _ in page.tags}.isdisjoint({"script", "link", "iframe", "object"})
    images = [attrs["src"] for tag, attrs in page.tags if tag == "img"]
    assert len(images) == 2  # the drive's timeline and worst grid
    for src in images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == PNG
    for tag, attrs in page.tags:
        for key in ("src", "href"):
            value = attrs.get(key)
            if value is None or value.startswith("data:"):
                continue
            assert value.startswith("#") and value[1:] in page.ids, (tag, value)
    assert "http:" not in text and "https:" not in text and "url(" not in text
    # The episode, in seconds from the recording's start.
    assert "<td>partial_occlusion</td>" in text and ">4.000<" in text and ">6.900<" in text

"""Streaming detector on simulated drives with moving traffic, and on a real recording.

    python benchmarks/stream.py [--model pretrained/default] [--rates 10,20]
        [--normal-frames 10000] [--episodes 16] [--pcap ../shared/realdata/vlp16_veloview.pcap]

Per spin rate (HDL-32E at 10 Hz and 20 Hz):

1. Fault episodes: per fault (channel failure by rings, channel failure by clusters, global
   occlusion, partial occlusion), `episodes` drives of 30 sweeps with moving traffic and the
   fault switched on at frame 10, its parameters fixed for the episode. Frames to alarm =
   frames from the onset to the frame at which the verifier concludes a lidar fault,
   inclusive (1 = the onset frame itself); in time = within ``l_counter_thresh + 2``.
   Localised = dead rings reported exactly (rings), the reported azimuth ranges overlapping
   the true blocked sectors and no other (partial occlusion), or "whole sweep" (global).
2. A normal drive of `normal-frames` sweeps through urban, highway and rural scenes with
   moving traffic, junction turns and pedestrians: a new scene every 100 frames, after a 3 s
   gap (a jump to another scene is a new drive, not a change a sensor sees), with one verifier
   throughout; every concluded fault there is a false alarm.
3. Latency: time of ``Verifier.observe`` per frame (range filter, sampling, the per-ring
   occupancy, the model and every stage; not the simulation), after a warm-up: over every
   frame above, while a second process simulates the next frames on the other core; and over
   300 normal frames simulated beforehand and timed twice with nothing else running (the
   detector alone on the CPU, as on a vehicle).

The per-frame observations (with their returns per ring and sector) are recorded, so the
replay tables run the pure verifier core again without the model: with the occupancy stage
off (the paper's three stages), and for other thresholds (c_thresh x l_counter_thresh).

Then the real VLP-16 recording through the stream CLI (``python -m jaxfault.stream --source
pcap``): its false alarms, and each fault injected by the project's generators from frame 10
(fixed parameters), with frames to alarm (target: within 5).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxfault.faults import FAULT_VARIANTS
from jaxfault.grid import RingCells
from jaxfault.memory import keep_freed_memory
from jaxfault.monitor import Verifier, VerifierConfig, init, scoring, update
from jaxfault.monitor import cli as stream_cli
from jaxfault.monitor.frames import pcap_frames, sim_frames
from jaxfault.monitor.inject import inject_faults
from jaxfault.predict import DEFAULT_MODEL, load_predictor

FAMILIES = ("urban", "highway", "rural")
# Each variant's episodes take seeds 10_000 + 100 * slot + episode: the slots the published
# figures were drawn with.
SEED_SLOT = {"channel_failure/rings": 0, "channel_failure/clusters": 1, "global_occlusion": 2,
             "partial_occlusion": 3}  # fmt: skip
ONSET, EPISODE = 10, 30
OFF_ROWS = ((0.9, 3), (0.95, 2), (0.95, 3))  # replayed with the occupancy stage off
GAP_S = 3.0  # between the normal drive's segments: each new scene is a new drive
PCAP = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "vlp16_veloview.pcap"


def _segment(args):
    """Frames of one simulated segment as plain tuples (picklable)."""
    seed, count, family, faults, hz = args
    frames = sim_frames(
        count, faults=faults, seed=seed, scene=family, segment=count, rotation_hz=hz
    )
    return [(f.xyz, f.ring, f.duration, f.label, f.fault) for f in frames]


def _segments(pool, jobs):
    """Results of `jobs` in order, computed ahead in the pool."""
    futures = [pool.submit(_segment, job) for job in jobs[:2]]
    for i in range(len(jobs)):
        if i + 2 < len(jobs):
            futures.append(pool.submit(_segment, jobs[i + 2]))
        result, futures[i] = futures[i].result(), None  # keep no sweeps once handed over
        yield result


def _run(verifier, frames, start, hz, latencies, observations):
    """Feeds frames from time `start` on; returns the verdicts and appends (label,
    observation) per frame."""
    verdicts = []
    for i, (xyz, ring, duration, label, _) in enumerate(frames):
        stamp = start + i / hz
        t0 = time.perf_counter()
        verdict = verifier.observe(xyz, stamp, duration=duration, ring=ring)
        latencies.append((time.perf_counter() - t0) * 1e3)
        observations.append((label, _light(verifier.last_observation)))
        verdicts.append(verdict)
    return verdicts


def _light(obs):
    """The observation with only what the core reads of its cells (returns per ring and
    sector, as float32), to keep 20,000 recorded frames small."""
    if obs.cells is None:
        return obs
    c = obs.cells
    return dataclasses.replace(
        obs, cells=RingCells(c.counts.astype(np.float32), None, None, None, c.firings, c.n_rings)
    )


def _lidar(verdict):
    """(a lidar fault is latched, one was concluded at this frame)."""
    return (
        any(f.kind == "lidar_fault" for f in verdict.faults),
        any(f.kind == "lidar_fault" for f in verdict.new_faults),
    )


def _frames_to_alarm(latched):
    labels = ["normal"] * ONSET + ["fault"] * (len(latched) - ONSET)
    (episode,) = scoring.episodes(labels, latched)
    return episode.frames_to_alarm


def _overlaps(a0, a1, centre, width):
    """Whether the azimuth range [a0, a1] (degrees, counter-clockwise, may wrap) overlaps
    the sector centre +- width / 2."""
    span = (a1 - a0) % 360.0 or 360.0
    mid = (a0 + span / 2.0) % 360.0
    return abs((mid - centre + 180.0) % 360.0 - 180.0) <= (span + width) / 2.0


def localised(kind: str, params: dict, location: dict | None) -> bool | None:
    """Whether a concluded fault's location matches the injected one (None: not judged)."""
    if kind == "channel_failure/rings":
        true = set(np.flatnonzero(params["dropped_rings"]).tolist())
        return bool(location) and set(location.get("rings") or ()) == true
    if kind == "global_occlusion":
        return bool(location) and location.get("kind") == "whole_sweep"
    if kind == "partial_occlusion":
        k = int(params["n_sectors"])
        sectors = list(zip(params["centre_deg"][:k], params["width_deg"][:k], strict=True))
        ranges = (location or {}).get("azimuth_deg") or []
        return bool(ranges) and all(any(_overlaps(*r, c, w) for c, w in sectors) for r in ranges)
    return None


def _observable(observations) -> set[int]:
    """Rings that gave at least two full sectors' worth of returns (median over the clean
    frames before the onset): the dead rings any comparison with earlier frames can see."""
    counts = [obs.cells for _, obs in observations[:ONSET] if obs.cells is not None]
    if not counts:
        return set()
    rings = max(c.n_rings for c in counts)
    sums = [np.pad(c.counts.sum(axis=1), (0, rings - c.n_rings)) / (c.firings / 36) for c in counts]
    return set(np.flatnonzero(np.median(sums, axis=0) >= 2.0).tolist())


def _episode_row(kind, verdicts, params, config, observations):
    latched = [_lidar(v)[0] for v in verdicts]
    to_alarm = _frames_to_alarm(latched)
    fault = next((f for v in verdicts for f in v.new_faults if f.kind == "lidar_fault"), None)
    seen = None
    if kind == "channel_failure/rings" and fault is not None:
        true = set(np.flatnonzero(params["dropped_rings"]).tolist()) & _observable(observations)
        seen = set((fault.location or {}).get("rings") or ()) == true
    return {
        "to_alarm": to_alarm,
        "in_time": scoring.in_time(to_alarm, config.l_counter_thresh),
        "class": None if fault is None else fault.fault_class,
        "localised": None if fault is None else localised(kind, params, fault.location),
        "observable": seen,
        "location": None if fault is None else fault.location,
    }


def replay(episodes, normal, config):
    """(false alarms in the normal drive, frames to alarm per episode, core ms per frame)
    for recorded observations through the pure core under `config`."""
    times = []

    def run(observations):
        state, out = init(config), []
        for _, obs in observations:
            t0 = time.perf_counter()
            state, verdict = update(state, obs, config)
            times.append((time.perf_counter() - t0) * 1e3)
            out.append(_lidar(verdict))
        return out

    alarms = sum(new for _, new in run(normal))
    to_alarm = [_frames_to_alarm([latched for latched, _ in run(e)]) for _, e in episodes]
    return alarms, to_alarm, float(np.median(times))


def _table_row(name, values, config):
    ok = [v for v in values if v is not None]
    med = f"{np.median(ok):.0f}" if ok else "-"
    in_time = sum(scoring.in_time(v, config.l_counter_thresh) for v in values)
    return f"| {name} | {len(values)} | {len(ok)} | {in_time} | {med} | {max(ok) if ok else '-'} |"


def _quiet_latency(predictor, config, hz, pool, segments=3, repeats=2):
    """Per-frame latency of ``Verifier.observe`` with nothing else running: `segments`
    normal drives are simulated first, then timed `repeats` times (a vehicle computer runs
    the detector, not a simulator, beside the sensor driver)."""
    jobs = [(30_000 + s, 100, FAMILIES[s % 3], (), hz) for s in range(segments)]
    drives = [f.result() for f in [pool.submit(_segment, job) for job in jobs]]
    times = []
    for _ in range(repeats):
        for frames in drives:
            with Verifier(predictor, config) as verifier:
                _run(verifier, frames, 0.0, hz, times, [])
    return times


def bench_rate(predictor, config, hz, args, pool):
    print(f"\n## HDL-32E at {hz:g} Hz")
    with Verifier(predictor, config) as warm:
        for xyz, ring, duration, *_ in _segment((999, 3, "urban", (), hz)):
            warm.observe(xyz, 0.0, duration=duration, ring=ring)
    latencies, episodes, rows = [], [], {kind: [] for kind in FAULT_VARIANTS}
    jobs = []
    for kind in FAULT_VARIANTS:
        for e in range(args.episodes):
            seed = 10_000 + 100 * SEED_SLOT[kind] + e
            jobs.append((seed, EPISODE, FAMILIES[e % 3], ((kind, ONSET, None),), hz))
    start = time.perf_counter()
    for job, frames in zip(jobs, _segments(pool, jobs), strict=True):
        kind = job[3][0][0]
        observations = []
        with Verifier(predictor, config) as verifier:
            verdicts = _run(verifier, frames, 0, hz, latencies, observations)
        episodes.append((kind, observations))
        rows[kind].append(_episode_row(kind, verdicts, frames[-1][4], config, observations))
    print(f"fault episodes: {time.perf_counter() - start:.0f} s")

    segments = -(-args.normal_frames // 100)
    jobs = [
        (20_000 + s, min(100, args.normal_frames - 100 * s), FAMILIES[s % 3], (), hz)
        for s in range(segments)
    ]
    verifier = Verifier(predictor, config)
    quiet = _quiet_latency(predictor, config, hz, pool)
    false_alarms, done, normal, start = [], 0, [], time.perf_counter()
    for s, frames in enumerate(_segments(pool, jobs)):
        verdicts = _run(verifier, frames, done / hz + GAP_S * s, hz, latencies, normal)
        for i, v in enumerate(verdicts):
            for f in v.new_faults:
                if f.kind == "lidar_fault":
                    false_alarms.append((done + i, jobs[s][2], f.fault_class, f.location))
        done += len(frames)
        if (s + 1) % 20 == 0:
            print(f"  {done} normal frames: {len(false_alarms)} false alarms", flush=True)
    verifier.close()
    print(f"normal drive: {time.perf_counter() - start:.0f} s")

    print(f"\nframes to alarm (onset = 1; in time = within l_counter_thresh + 2 = "
          f"{config.l_counter_thresh + 2}), class named and location:")  # fmt: skip
    print("| fault | episodes | concluded | in time | median | max | class right | localised |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for kind, values in rows.items():
        base = _table_row(kind, [r["to_alarm"] for r in values], config)
        right = sum(r["class"] == kind.split("/")[0] for r in values)
        judged = [r["localised"] for r in values if r["localised"] is not None]
        where = f"{sum(judged)} of {len(judged)}" if kind != "channel_failure/clusters" else "-"
        print(f"{base} {right} | {where} |")
    every = [r for values in rows.values() for r in values]
    print(f"concluded within l_counter_thresh + 2: {sum(r['in_time'] for r in every)} of "
          f"{len(every)} episodes")  # fmt: skip
    seen = [r["observable"] for r in rows["channel_failure/rings"] if r["observable"] is not None]
    print(f"channel failure by rings, the dead rings that returned before the onset (two "
          f"sectors' worth or more) reported exactly: {sum(seen)} of {len(seen)}")  # fmt: skip
    clusters = [str(r["location"]) for r in rows["channel_failure/clusters"]]
    print(f"channel failure by clusters located as: {sorted(set(clusters))[:6]}")
    print(f"\nfalse alarms: {len(false_alarms)} in {done} normal frames")
    for alarm in false_alarms:
        print(f"  frame {alarm[0]} ({alarm[1]}): {alarm[2]} at {alarm[3]}")
    lat = np.asarray(latencies)
    p50, p95 = np.median(lat), np.percentile(lat, 95)
    print(f"latency per frame (every stage on), while the next frames are simulated on the "
          f"other core: median {p50:.1f} ms, p95 {p95:.1f} ms, max {lat.max():.1f} ms over "
          f"{len(lat)} frames")  # fmt: skip
    q50, q95 = np.median(quiet), np.percentile(quiet, 95)
    print(f"latency per frame (every stage on), the detector alone on the CPU: median "
          f"{q50:.1f} ms, p95 {q95:.1f} ms, max {np.max(quiet):.1f} ms over {len(quiet)} "
          "frames")  # fmt: skip

    off = dataclasses.replace(config, occupancy=False)
    print("\nreplay through the pure core (false alarms per 10,000 normal frames; episodes "
          "concluded in time; core time per frame):")  # fmt: skip
    print("| stages | c_thresh | l_counter_thresh | false alarms | in time | missed | core ms |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for label, base in (("all four", config), ("occupancy off", off)):
        for c in (0.5, 0.9, 0.95, 0.99):
            for l_counter in (1, 2, 3):
                cfg = dataclasses.replace(base, c_thresh=c, l_counter_thresh=l_counter)
                if label == "occupancy off" and (c, l_counter) not in OFF_ROWS:
                    continue
                alarms, ep, core = replay(episodes, normal, cfg)
                rate = alarms / max(len(normal), 1) * 1e4
                in_time = sum(scoring.in_time(v, cfg.l_counter_thresh) for v in ep)
                missed = sum(v is None for v in ep)
                print(f"| {label} | {c} | {l_counter} | {rate:.1f} | {in_time} of {len(ep)} | "
                      f"{missed} | {core:.2f} |")  # fmt: skip
    return lat


def bench_pcap(model, path, config):
    """The real recording through the stream CLI, clean and with each fault from frame 10."""
    print(f"\n## real VLP-16 recording ({path.name}) through python -m jaxfault.stream")
    print("| injected | frames | lidar faults concluded | frames to alarm | class | localised | "
          "location |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for fault in ("none", *FAULT_VARIANTS):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "out.jsonl"
            argv = ["--source", "pcap", "--path", str(path), "--sensor", "vlp16",
                    "--model", str(model), "--output", str(out)]  # fmt: skip
            if fault != "none":
                argv += ["--fault", f"{fault}@{ONSET}"]
            for field in dataclasses.fields(config):
                if getattr(config, field.name) != field.default:
                    argv += [f"--{field.name.replace('_', '-')}", str(getattr(config, field.name))]
            if stream_cli.main(argv) != 0:
                raise SystemExit(f"the stream CLI failed on {path}")
            summary = json.loads(out.read_text().splitlines()[-1])["summary"]
        lidar = [f for f in summary["faults"] if f["kind"] == "lidar_fault"]
        onsets = summary.get("onsets") or [{}]
        to_alarm = onsets[0].get("frames_to_alarm", "-")
        first = lidar[0] if lidar else {}
        where = "-"
        if fault != "none" and first:
            injected = inject_faults(
                pcap_frames(str(path), sensor="vlp16"), ((fault, ONSET, None),)
            )
            params = next(f.fault for f in injected if f.fault is not None)
            where = localised(fault, params, first.get("location"))
        named, location = first.get("fault_class", "-"), first.get("location", "-")
        print(f"| {fault} | {summary['frames']} | {len(lidar)} | {to_alarm} | {named} | "
              f"{where} | {location} |")  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(DEFAULT_MODEL))
    parser.add_argument("--rates", default="10,20", help="spin rates, Hz, comma-separated")
    parser.add_argument("--normal-frames", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--pcap", default=str(PCAP), help="a real VLP-16 pcap ('' skips it)")
    parser.add_argument("--occupancy", default="true", help="run the occupancy stage live")
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does

    predictor = load_predictor(args.model)
    config = VerifierConfig(occupancy=args.occupancy.lower() in ("true", "1", "yes", "on"))
    print(f"model {args.model}; verifier {config}")
    spawn = multiprocessing.get_context("spawn")  # JAX is multithreaded: never fork it
    with concurrent.futures.ProcessPoolExecutor(
        1, mp_context=spawn, initializer=keep_freed_memory
    ) as pool:
        for hz in (float(r) for r in args.rates.split(",")):
            bench_rate(predictor, config, hz, args, pool)
    if args.pcap:
        bench_pcap(args.model, Path(args.pcap), config)


if __name__ == "__main__":
    main()

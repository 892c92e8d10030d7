"""Streaming detector on simulated drives: frames to alarm, false alarms, per-frame latency.

    python benchmarks/stream.py [--model pretrained/default] [--normal-frames 10000]
        [--episodes 16] [--record stream_obs.npz]

1. Fault episodes: per fault class, `episodes` drives of 30 sweeps (10 Hz) with the fault
   switched on at frame 10; frames to alarm = frames from the onset to the frame at which the
   verifier concludes a lidar fault, inclusive (1 = the onset frame itself).
2. A normal drive of `normal-frames` sweeps through urban, highway and rural scenes (a new
   scene every 100 frames); every concluded fault there is a false alarm.
3. Latency: time of ``Verifier.observe`` per frame (range filter, sampling, the model and the
   verifier; not the simulation), after a warm-up, while a second process simulates the next
   frames on the other core.

The per-frame observations are recorded, so the last table replays them through the pure
verifier core for other thresholds (c_thresh x l_counter_thresh) without rerunning the model.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import multiprocessing
import time

import numpy as np

from jaxfault import CLASSES, scoring
from jaxfault.predict import DEFAULT_MODEL, load_predictor
from jaxfault.stream import sim_frames
from jaxfault.verifier import FrameObservation, Verifier, VerifierConfig, init, update

FAMILIES = ("urban", "highway", "rural")
ONSET, EPISODE = 10, 30


def _segment(args):
    """Frames of one simulated segment as plain tuples (picklable)."""
    seed, count, family, faults = args
    frames = sim_frames(count, faults=faults, seed=seed, scene=family, segment=count)
    return [(f.xyz, f.duration, f.label) for f in frames]


def _segments(pool, jobs):
    """Results of `jobs` in order, computed ahead in the pool."""
    futures = [pool.submit(_segment, job) for job in jobs[:2]]
    for i in range(len(jobs)):
        if i + 2 < len(jobs):
            futures.append(pool.submit(_segment, jobs[i + 2]))
        yield futures[i].result()


def _run(verifier, frames, start_index, latencies, observations):
    """Feeds (xyz, duration, label) frames; per frame, (lidar fault latched, newly concluded)."""
    concluded = []
    for i, (xyz, duration, label) in enumerate(frames):
        stamp = (start_index + i) / 10.0
        t0 = time.perf_counter()
        verdict = verifier.observe(xyz, stamp, duration=duration)
        latencies.append((time.perf_counter() - t0) * 1e3)
        p = verdict.probabilities
        observations.append(
            (
                label,
                verdict.n_points,
                duration,
                None if p is None else tuple(p[c] for c in CLASSES),
            )
        )
        concluded.append(_lidar(verdict))
    return concluded


def _lidar(verdict):
    """(a lidar fault is latched, one was concluded at this frame)."""
    return (
        any(f.kind == "lidar_fault" for f in verdict.faults),
        any(f.kind == "lidar_fault" for f in verdict.new_faults),
    )


def _episode(concluded):
    """The fault episode of one recorded drive (fault from ONSET to the end), scored by
    :mod:`jaxfault.scoring` as the stream CLI scores it."""
    labels = ["normal"] * ONSET + ["fault"] * (len(concluded) - ONSET)
    (episode,) = scoring.episodes(labels, [latched for latched, _ in concluded])
    return episode


def _frames_to_alarm(concluded):
    """Frames from the onset to the first latched lidar fault (None if missed or early)."""
    return _episode(concluded).frames_to_alarm


def _in_time(frames_to_alarm, config):
    return scoring.in_time(frames_to_alarm, config.l_counter_thresh)


def replay(episodes, normal, config):
    """(false alarms in the normal drive, frames to alarm per episode) for recorded frames."""

    def run(observations):
        state, out = init(config), []
        for _, n_points, duration, probs in observations:
            state, verdict = update(state, FrameObservation(0.0, n_points, duration, probs), config)
            out.append(_lidar(verdict))
        return out

    alarms = sum(new for _, new in run(normal))
    return alarms, [_frames_to_alarm(run(e)) for e in episodes]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(DEFAULT_MODEL))
    parser.add_argument("--normal-frames", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--record", help="save the per-frame observations (npz)")
    args = parser.parse_args()

    predictor = load_predictor(args.model)
    config = VerifierConfig()
    print(f"model {args.model}; verifier {config}")
    warm = Verifier(predictor, config)
    for xyz, duration, _ in _segment((999, 3, "urban", ())):
        warm.observe(xyz, 0.0, duration=duration)

    latencies, episodes = [], []  # recorded (label, n_points, duration, probs) per frame
    spawn = multiprocessing.get_context("spawn")  # JAX is multithreaded: never fork it
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=spawn) as pool:
        jobs, names = [], []
        for name in CLASSES[1:]:
            for e in range(args.episodes):
                seed = 10_000 + 100 * CLASSES.index(name) + e
                jobs.append((seed, EPISODE, FAMILIES[e % 3], ((name, ONSET, None),)))
                names.append(name)
        to_alarm = {name: [] for name in CLASSES[1:]}
        start = time.perf_counter()
        for name, frames in zip(names, _segments(pool, jobs), strict=True):
            episodes.append([])
            concluded = _run(Verifier(predictor, config), frames, 0, latencies, episodes[-1])
            to_alarm[name].append(_frames_to_alarm(concluded))
        print(f"fault episodes: {time.perf_counter() - start:.0f} s")

        segments = -(-args.normal_frames // 100)
        jobs = [
            (20_000 + s, min(100, args.normal_frames - 100 * s), FAMILIES[s % 3], ())
            for s in range(segments)
        ]
        verifier = Verifier(predictor, config)
        false_alarms, frames_done, start = 0, 0, time.perf_counter()
        observations = []
        for s, frames in enumerate(_segments(pool, jobs)):
            concluded = _run(verifier, frames, frames_done, latencies, observations)
            false_alarms += sum(new for _, new in concluded)
            frames_done += len(frames)
            if (s + 1) % 10 == 0:
                print(f"  {frames_done} normal frames: {false_alarms} false alarms", flush=True)
        print(f"normal drive: {time.perf_counter() - start:.0f} s")

    print(f"\nframes to alarm (onset = 1; l_counter_thresh + 2 = {config.l_counter_thresh + 2}):")
    print("| fault | episodes | concluded | median | max |")
    print("| --- | --- | --- | --- | --- |")
    for name, values in to_alarm.items():
        ok = [v for v in values if v is not None]
        med = f"{np.median(ok):.0f}" if ok else "-"
        print(f"| {name} | {len(values)} | {len(ok)} | {med} | {max(ok) if ok else '-'} |")
    in_time = [_in_time(v, config) for values in to_alarm.values() for v in values]
    print(f"concluded within l_counter_thresh + 2: {sum(in_time)} of {len(in_time)} episodes")
    print(f"\nfalse alarms: {false_alarms} in {frames_done} normal frames "
          f"({false_alarms / max(frames_done, 1) * 1e4:.1f} per 10,000)")  # fmt: skip
    lat = np.asarray(latencies)
    print(f"latency per frame: median {np.median(lat):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms,"
          f" max {lat.max():.1f} ms over {len(lat)} frames")  # fmt: skip

    recorded = [o for e in episodes for o in e] + observations
    labels = np.array([label for label, _, _, p in recorded if p])
    c_model = np.array([1 - p[0] for _, _, _, p in recorded if p])
    normal_c, fault_c = c_model[labels == "normal"], c_model[labels != "normal"]
    print(f"\nc_model on normal frames: p50 {np.median(normal_c):.3f}, p99 "
          f"{np.percentile(normal_c, 99):.3f}, max {np.max(normal_c):.3f}; on fault frames: "
          f"p5 {np.percentile(fault_c, 5):.3f}, p50 {np.median(fault_c):.3f}")  # fmt: skip
    print(f"frames flagged at c_model >= {config.c_thresh} (on fault frames: per-frame recall):")
    for name in CLASSES:
        c = c_model[labels == name]
        print(f"  {name}: {np.mean(c >= config.c_thresh):.2%} of {len(c)}")
    print("\nreplay (false alarms / 10,000 normal frames; frames to alarm median, max; missed;")
    print("episodes concluded within l_counter_thresh + 2):")
    print("| c_thresh | l_counter_thresh | false alarms | median | max | missed | in time |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for c in (0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99):
        for l_counter in (1, 2, 3, 4):
            cfg = dataclasses.replace(config, c_thresh=c, l_counter_thresh=l_counter)
            alarms, ep = replay(episodes, observations, cfg)
            ok = [v for v in ep if v is not None]
            med = f"{np.median(ok):.0f}" if ok else "-"
            rate = alarms / max(len(observations), 1) * 1e4
            print(f"| {c} | {l_counter} | {rate:.1f} | {med} | "
                  f"{max(ok) if ok else '-'} | {len(ep) - len(ok)} | "
                  f"{sum(_in_time(v, cfg) for v in ep)} |")  # fmt: skip
    if args.record:
        probs = np.array([r[3] if r[3] else (np.nan,) * 4 for r in recorded])
        np.savez(
            args.record, label=np.array([r[0] for r in recorded]), probs=probs,
            n_points=np.array([r[1] for r in recorded]),
            episode=np.repeat(np.arange(len(episodes) + 1), [*map(len, episodes), len(observations)]),  # noqa: E501
        )  # fmt: skip


if __name__ == "__main__":
    main()

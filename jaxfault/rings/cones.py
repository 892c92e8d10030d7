"""Rings from geometry: the lasers' cones found in a sweep's elevations.

:class:`SweepAngles` holds a raw sweep's per-point angles, measured once, after the cone
apex's height (:func:`_origin_height`) and each azimuth sector's elevation offset
(:func:`elevation_offsets`: a tilted or pitching unit, motion and deskewing shift every
laser's cone alike within a sector). :func:`geometry_rings` finds the cones as peaks of the
elevation histogram by their prominence over counting noise (so that 128-beam units with
lasers 0.1 degree apart separate while a noisy cone does not split), inserts the dead lasers
that wider gaps show (:func:`with_dead`) and refines each return's ring for parallax. The
confidence helpers judge any numbering on these angles.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.signal import find_peaks

from jaxfault.geometry import azimuth, ranges, spread_sample
from jaxfault.rings.base import (
    FAR,
    MAX_LASERS,
    NO_RETURN,
    OFFSET_SECTORS,
    RingLayout,
    Rings,
    label_order,
    local_gaps,
)

_BIN = 0.01  # elevation histogram bin, degrees


class SweepAngles:
    """A raw sweep's per-point angles, computed once (azimuths when first asked for: a sweep
    followed by its firing blocks never needs them)."""

    def __init__(self, xyz: np.ndarray, apex_first: bool = False, origin_z: float | None = None):
        self.xyz = xyz
        self.n = len(xyz)
        self.returns = ranges(xyz) >= NO_RETURN
        self.n_returns = int(np.count_nonzero(self.returns))
        self.h = np.hypot(xyz[:, 0], xyz[:, 1])
        far = self.returns & (self.h > FAR)
        if np.count_nonzero(far) < min(2000, 0.2 * self.n_returns):  # indoors: every return
            far = self.returns
        self.far = far
        self.offsets: np.ndarray | None = None
        if origin_z is not None:  # known from an earlier sweep of the same mount
            self.origin_z = float(origin_z)  # the elevations when first asked for
            return
        # The cone apex's height, judged on elevations already freed of the sectors' offsets
        # (a tilt smears the cones too, and a shifted apex must not be asked to undo it).
        self.origin_z = 0.0
        self.elevation = self._elevation()
        offsets = np.zeros(OFFSET_SECTORS) if apex_first else elevation_offsets(self)
        self.origin_z = _origin_height(
            xyz[self.returns], self.h[self.returns], offset_at(self, offsets)[self.returns]
        )
        if self.origin_z:
            self.elevation = self._elevation()
            self.offsets = None

    def _elevation(self, idx=slice(None)) -> np.ndarray:
        """Degrees above the plane through the cone apex (``origin_z`` above the origin), of
        the points `idx`."""
        z = self.xyz[idx, 2] - self.origin_z if self.origin_z else self.xyz[idx, 2]
        return np.degrees(np.arctan2(z, np.maximum(self.h[idx], 1e-9)))

    @functools.cached_property
    def elevation(self) -> np.ndarray:
        return self._elevation()

    def elevation_at(self, idx: np.ndarray) -> np.ndarray:
        """The elevations of the points `idx` (indices), without computing the others'."""
        known = self.__dict__.get("elevation")
        return known[idx] if known is not None else self._elevation(idx)

    @functools.cached_property
    def azimuth(self) -> np.ndarray:
        return azimuth(self.xyz)

    @functools.cached_property
    def sector(self) -> np.ndarray:
        return np.minimum(
            (self.azimuth / (2 * np.pi) * OFFSET_SECTORS).astype(np.int64), OFFSET_SECTORS - 1
        )


def _origin_height(xyz: np.ndarray, h: np.ndarray, offset: np.ndarray) -> float:
    """Height (m) of the lasers' cone apex above the frame's origin: frames often sit a few
    centimetres off the optical centre (Ouster's sensor frame is 36 mm above its lidar
    frame), which bends near returns off their cone. The offset, within +-0.1 m in 5 mm
    steps, that makes the elevation histogram of returns 1-20 m out sharpest."""
    pick = (h > 1.0) & (h < 20.0)
    if np.count_nonzero(pick) < 200:
        return 0.0
    z, hh, off = xyz[pick, 2], h[pick], offset[pick]
    if len(z) > 8000:  # a subsample that does not depend on the point order
        order = np.lexsort((z, hh))[:: len(z) // 8000 + 1]
        z, hh, off = z[order], hh[order], off[order]

    def sharpness(dz: float) -> float:
        el = np.degrees(np.arctan2(z - dz, hh)) - off
        counts = np.bincount(((el + 91.0) / 0.02).astype(np.int64))
        return float(np.dot(counts, counts))

    def best_of(candidates) -> tuple[float, float]:
        best, best_score = 0.0, -np.inf
        for dz in candidates:  # the smallest offset among near-equal scores
            score = sharpness(float(dz))
            if score > best_score * (1.0 + 1e-3) or (abs(dz) < abs(best) and score >= best_score):
                best, best_score = float(dz), max(score, best_score)
        return best, best_score

    coarse, _ = best_of(np.arange(-0.1, 0.1001, 0.02))
    fine, _ = best_of(np.clip(np.arange(coarse - 0.015, coarse + 0.0151, 0.005), -0.1, 0.1))
    return fine


def geometry_rings(sweep: SweepAngles) -> Rings:
    """Rings from the sweep's elevations alone: the cones' peaks after the sectors' offsets
    (far returns, extended by near ones beyond their span), refined to the mean of their
    returns, with the dead lasers the gaps show, each return refined for parallax. Source
    ``geometry``; not trusted with fewer than four cones, and less sure with more than 128;
    never surer than the cones found make it (returns that only a cone inserted for a dead
    laser would hold are off their cones)."""
    offset = elevation_offsets(sweep)
    corrected = sweep.elevation - offset_at(sweep, offset)
    centres = _cone_peaks(corrected[sweep.far])
    if sweep.far.sum() < sweep.n_returns:
        # Lasers that see only what is near (the floor round a unit on a bench, a ceiling)
        # leave no far cone: near peaks beyond the far ones' span count too.
        near = _cone_peaks(corrected[sweep.returns])
        if len(centres) >= 2:
            centres = _extend(centres, near)
        elif len(near) > len(centres):
            centres = near
    if len(centres) == 0:
        return Rings(np.zeros(sweep.n, np.int32), 0, "none", 0.0)
    picked = corrected[sweep.returns]
    centres = _unsplit(centres)
    for _ in range(2):  # refine: centre = mean of the returns within a third of the gap
        centres = np.sort(_cone_means(picked, centres))
    seen = centres
    centres = with_dead(seen)
    ring = _parallax(sweep, corrected, centres, nearest(corrected, centres))
    layout = RingLayout("geometry", centres, sector_offsets=offset)
    far = corrected[sweep.far]
    confidence = _on_cones(far, ring[sweep.far], centres)
    if len(centres) > len(seen):
        # A dead laser returns nothing: returns that only a cone inserted for one puts on
        # a cone (a wide gap they fill: cones smeared, a frame off the unit) are off them.
        confidence = min(confidence, _on_cones(far, nearest(far, seen), seen))
    if len(centres) > 128:  # no spinning lidar has more lasers: cones split by parallax
        confidence *= 128 / len(centres)
    if len(centres) < 4:  # a cloud whose cones were not found, not a unit with 1-3 lasers
        confidence = 0.0
    return Rings(ring, len(centres), "geometry", confidence, None, layout)


def _parallax(sweep: SweepAngles, corrected, centres, ring) -> np.ndarray:
    """Rings refined for parallax: a laser whose origin sits off the frame's bends its cone as
    ``a + b / h`` (h the horizontal distance). Twice: fit (a, b) per ring on the returns 1 m
    out and beyond, then move each return to the ring, among its own and the two either
    side, that predicts its elevation best. Kept only where the fit explains more returns."""
    n = len(centres)
    if n < 3:
        return ring
    pick = sweep.returns & (sweep.h > 1.0)
    x, y = 1.0 / np.maximum(sweep.h, 1e-3), corrected
    before = _fit_share(ring, pick, x, y, n)
    best, best_share = ring, before[0]
    current = ring
    for _ in range(2):
        a, b = _fit_share(current, pick, x, y, n)[1:]
        options = np.clip(current[:, None] + np.arange(-2, 3)[None, :], 0, n - 1)
        predicted = a[options] + b[options] * np.minimum(x, 1.0)[:, None]
        error = np.where(np.isnan(predicted), np.inf, np.abs(predicted - y[:, None]))
        current = options[np.arange(len(y)), error.argmin(axis=1)].astype(np.int32)
        share = _fit_share(current, pick, x, y, n)[0]
        if share > best_share:
            best, best_share = current, share
    return best


def _fit_share(ring, pick, x, y, n):
    """(share of `pick` returns within a third of the local gap of their ring's a + b x fit,
    a (n,), b (n,)); rings without returns get NaN."""
    r = ring[pick].astype(np.int64)
    xs, ys = x[pick], y[pick]
    s1 = np.bincount(r, minlength=n).astype(np.float64)
    sx, sy = np.bincount(r, xs, n), np.bincount(r, ys, n)
    sxx, sxy = np.bincount(r, xs * xs, n), np.bincount(r, xs * ys, n)
    det = s1 * sxx - sx**2
    ok = (s1 >= 10) & (det > 1e-9 * np.maximum(s1, 1) ** 2)
    b = np.where(ok, (s1 * sxy - sx * sy) / np.where(ok, det, 1.0), 0.0)
    a = np.where(s1 > 0, (sy - b * sx) / np.maximum(s1, 1), np.nan)
    alive = np.flatnonzero(s1 > 0)
    if len(alive) < 2:
        return 0.0, a, b
    order = alive[np.argsort(a[alive])]
    local = np.full(n, np.inf)
    local[order] = local_gaps(a[order])
    residual = ys - (a[r] + b[r] * xs)
    return float(np.mean(np.abs(residual) <= local[r] / 3.0)), a, b


def _extend(centres: np.ndarray, near: np.ndarray) -> np.ndarray:
    """The far cones extended by the near-return peaks beyond their span, outwards from each
    end, each at least 0.8 of the end's far gap from the last one kept (near returns bend a
    cone by parallax into several peaks; lasers do not crowd together past the far ones)."""
    out = list(centres)
    for side in (-1, 1):
        edge = centres[0] if side < 0 else centres[-1]
        gap = centres[1] - centres[0] if side < 0 else centres[-1] - centres[-2]
        beyond = np.sort(near[(near - edge) * side > 0.5 * gap] * side) * side
        last = edge
        for peak in beyond:
            if abs(peak - last) >= 0.8 * gap:
                out.append(float(peak))
                last = peak
    return np.sort(np.asarray(out))


def offset_at(sweep: SweepAngles, offset: np.ndarray) -> np.ndarray:
    """(N,) the sectors' elevation offsets at each point's azimuth, interpolated linearly
    between sector centres (a step per sector would leave a tilt's residual of up to half a
    sector's change, enough to merge an HDL-64E's lasers 0.09 degree apart)."""
    if not np.any(offset):
        return np.zeros(sweep.n)
    centres = (np.arange(OFFSET_SECTORS) + 0.5) * (2 * np.pi / OFFSET_SECTORS)
    return np.interp(sweep.azimuth, centres, offset, period=2 * np.pi)


def elevation_offsets(sweep: SweepAngles) -> np.ndarray:
    """(S,) elevation offset of each azimuth sector, degrees: each sector's far-return
    elevation histogram is aligned with the previous one's (within 0.16 degree), walking round
    the turn from the densest; the walk's closing error is spread over it (cached)."""
    if sweep.offsets is not None:
        return sweep.offsets
    el, sector = sweep.elevation[sweep.far], sweep.sector[sweep.far]
    sweep.offsets = np.zeros(OFFSET_SECTORS)
    if len(el) < 100:
        return sweep.offsets
    low = float(el.min()) - 1.0
    bins = max(1, int((float(el.max()) + 1.0 - low) / 0.02))
    idx = np.clip(((el - low) / 0.02).astype(np.int64), 0, bins - 1)
    hist = np.bincount(sector * bins + idx, minlength=OFFSET_SECTORS * bins).reshape(
        OFFSET_SECTORS, bins
    )
    counts = hist.sum(axis=1)
    kernel = np.exp(-0.5 * (np.arange(-4, 5) / 2.0) ** 2)
    start = int(np.argmax(counts))
    walk = [(start + k) % OFFSET_SECTORS for k in range(OFFSET_SECTORS)]
    valid = [s for s in walk if counts[s] >= 30]
    if len(valid) < 4:
        return sweep.offsets
    hist = np.stack([np.convolve(h, kernel, mode="same") for h in hist.astype(np.float64)])
    pairs = np.array(valid + [start])
    prev, cur = hist[pairs[:-1]], hist[pairs[1:]]
    max_shift = 8  # bins of 0.02 degree
    scores = []
    for d in range(-max_shift, max_shift + 1):  # cur shifted down by d bins against prev
        if d >= 0:
            scores.append(np.sum(prev[:, : bins - d] * cur[:, d:], axis=1))
        else:
            scores.append(np.sum(prev[:, -d:] * cur[:, : bins + d], axis=1))
    relative = np.argmax(np.stack(scores, axis=1), axis=1) - max_shift
    total = np.cumsum(relative)
    closing = total[-1]  # back at the start: should be 0
    value = dict(zip(valid, np.r_[0, total[:-1]], strict=True))
    shift, last = np.zeros(OFFSET_SECTORS), 0.0
    for k, s in enumerate(walk):  # sectors with too few returns keep the previous one's
        last = value.get(s, last)
        shift[s] = last - closing * k / OFFSET_SECTORS
    offsets = shift * 0.02
    sweep.offsets = offsets - np.median(offsets)
    return sweep.offsets


def _cone_peaks(sample: np.ndarray) -> np.ndarray:
    """Elevations (degrees, ascending) of the lasers' cones in `sample`.

    A cone's width is not known in advance (a calibrated table gives sharp cones, parallax
    and deskewing wide ones): the histogram is smoothed at growing scales, and the finest
    scale whose peaks could be a sensor's lasers (at most 256, no cone split in two:
    :func:`_split_pairs`) gives the cones."""
    if len(sample) == 0:
        return np.zeros(0)
    low, high = float(sample.min()) - 1.0, float(sample.max()) + 1.0
    bins = max(3, int((high - low) / _BIN))
    counts, edges = np.histogram(sample, bins=bins, range=(low, high))
    centres = np.zeros(0)
    for sigma in (2.0, 5.0, 15.0, 40.0):  # bins of 0.01 degree
        peaks, smooth = _peaks_at(counts, sigma)
        centres = (edges[peaks] + edges[peaks + 1]) / 2.0
        close = _split_pairs(peaks, smooth)
        # Sharp cones may show one close pair of a real table (the HDL-64E's 0.09 degree).
        if len(centres) <= MAX_LASERS and close <= (1 if sigma == 2.0 else 0):
            break
    return centres


def _split_pairs(peaks: np.ndarray, smooth: np.ndarray) -> int:
    """Pairs of neighbouring peaks (indices into the smoothed histogram `smooth`) that look
    like one cone split in two at too fine a scale: closer than 0.3 of the median gap, with
    the histogram between them staying above a quarter of the lower peak. Two lasers' cones
    empty the histogram between them however close they are, so that a dense unit's live
    lasers 0.1 degree apart, beside dead ones a degree away (which widen the median gap), are
    no split."""
    gaps = np.diff(peaks)
    if len(gaps) < 2:
        return 0
    split = 0
    for i in np.flatnonzero(gaps < 0.3 * np.median(gaps)):
        left, right = peaks[i], peaks[i + 1]
        lower = min(smooth[left], smooth[right])
        split += int(smooth[left : right + 1].min() > 0.25 * lower)
    return split


def _peaks_at(counts, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The histogram `counts` smoothed by a Gaussian of `sigma` bins, and the indices of its
    peaks that stand above counting noise."""
    half = int(3 * sigma)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    smooth = np.convolve(counts, kernel, mode="same")
    # A peak must rise 4 sigma of Poisson noise (of the smoothed count) and a quarter of its
    # height above the deeper of the valleys to its neighbours.
    noise = np.sqrt(np.maximum(smooth, 1.0) * float(np.sum(kernel**2)))
    peaks, props = find_peaks(smooth, prominence=1e-9)
    keep = (props["prominences"] >= 4.0 * noise[peaks]) & (
        props["prominences"] >= 0.25 * smooth[peaks]
    )
    peaks = peaks[keep]
    if len(peaks) == 0:
        return peaks, smooth
    heights = smooth[peaks]
    # A laser's cone holds at least a twentieth of a typical laser's returns.
    return peaks[heights >= 0.05 * np.percentile(heights, 90)], smooth


def _unsplit(centres: np.ndarray) -> np.ndarray:
    """Ascending cone peaks with each pair closer than 0.15 of every gap beside it (the one gap
    at an edge) merged at their midpoint: one laser whose near and far returns lie on two
    cones (its offset from the frame's origin bends the near ones), where the lasers either
    side are degrees away (a VLP-32C's lowest ones, 4-9 degrees apart). No published table
    has such a pair: the smallest gap of any is 0.28 of its neighbours' (the HDL-64E's 0.09
    degree beside 0.32)."""
    centres = np.asarray(centres, np.float64)
    while len(centres) >= 3:
        gaps = np.diff(centres)
        beside = np.minimum(np.r_[np.inf, gaps[:-1]], np.r_[gaps[1:], np.inf])
        split = np.flatnonzero(gaps < 0.15 * beside)
        if not len(split):
            break
        i = int(split[np.argmin(gaps[split] / beside[split])])
        centres = np.r_[centres[:i], (centres[i] + centres[i + 1]) / 2, centres[i + 2 :]]
    return centres


def with_dead(centres: np.ndarray) -> np.ndarray:
    """Centres with interpolated entries inserted for dead lasers.

    An interior gap between peaks (not the first or last) wider than 1.8 times the mean of
    the (up to) two gaps on each side of it, on the wider side, holds round(gap / spacing) - 1
    lasers. The spacing is the finer side's mean where the sides agree within 1.6 times, else
    the wider side's (a laser dead where a sparse spacing meets a dense one is not counted by
    the dense one). Means of two, so that a table whose gaps alternate (the HDL-64E's
    between 0.17 and 0.37 degree, the OS0-128's four-laser stagger) shows no dead laser, nor
    does any published table. A run of dead lasers is found; a single one beside a run, or
    two single ones a laser apart, are not; a single dead laser of a published table gets at
    most one cone too many (where its own gaps were wider than its neighbours').
    """
    if len(centres) < 4:
        return centres
    spacing = np.diff(centres)
    out = [centres[0]]
    for i in range(len(spacing)):
        if 0 < i < len(spacing) - 1:
            before, after = spacing[max(0, i - 2) : i], spacing[i + 1 : i + 3]
            finer, wider = sorted((before.mean(), after.mean()))
            # A side holding two cones closer than 0.15 of it (one laser split, a label
            # repeated: no published table has such a pair) is no reference.
            near = min(before.min(), after.min())
            if near > 0.15 * wider and spacing[i] > 1.8 * wider:
                step = finer if wider < 1.6 * finer else wider
                missing = min(int(round(spacing[i] / step)) - 1, MAX_LASERS)
                out.extend(centres[i] + spacing[i] * np.arange(1, missing + 1) / (missing + 1))
        out.append(centres[i + 1])
    return np.asarray(out)


def nearest(values: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """int32 index of the nearest of ascending `centres` for each value."""
    if len(centres) == 1:
        return np.zeros(len(values), np.int32)
    upper = np.clip(np.searchsorted(centres, values), 1, len(centres) - 1)
    nearer_upper = centres[upper] - values < values - centres[upper - 1]
    return np.where(nearer_upper, upper, upper - 1).astype(np.int32)


def _cone_means(values: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Each centre moved to the mean of the values within a third of its local gap."""
    if len(centres) < 2:
        return centres
    ring = nearest(values, centres)
    local = local_gaps(centres)
    near = np.abs(values - centres[ring]) <= local[ring] / 3.0
    n = np.bincount(ring[near], minlength=len(centres))
    total = np.bincount(ring[near], values[near], minlength=len(centres))
    return np.where(n > 0, total / np.maximum(n, 1), centres)


def medians(values: np.ndarray, label: np.ndarray, n: int) -> np.ndarray:
    """(n,) the lower median of `values` per label 0 .. n - 1 (NaN for a label without any):
    the returns grouped by label with a stable radix sort, then each group's middle value
    selected (``np.partition``), the value a full sort would put there."""
    out = np.full(n, np.nan)
    if len(values) == 0:
        return out
    order = label_order(label)
    v, lab = values[order], label[order]
    starts = np.searchsorted(lab, np.arange(n))
    ends = np.searchsorted(lab, np.arange(n), side="right")
    for i in np.flatnonzero(ends > starts):
        group = v[starts[i] : ends[i]]
        k = (len(group) - 1) // 2
        out[i] = np.partition(group, k)[k]
    return out


def cone_confidence(sweep: SweepAngles, ring: np.ndarray, centres: np.ndarray, offset) -> float:
    """Share of far returns within a third of the local ring gap of their ring's centre."""
    corrected = (sweep.elevation - offset_at(sweep, offset))[sweep.far]
    return _on_cones(corrected, ring[sweep.far], centres)


def _on_cones(elevation: np.ndarray, ring: np.ndarray, centres: np.ndarray) -> float:
    """:func:`cone_confidence` of returns at these (offset-corrected) elevations."""
    if len(centres) == 0:
        return 0.0
    if len(centres) == 1:
        return 1.0
    r = np.clip(ring, 0, len(centres) - 1)
    local = local_gaps(centres)
    ok = np.abs(elevation - centres[r]) <= local[r] / 3.0
    return float(np.mean(ok)) if len(ok) else 0.0


def fit_confidence(sweep, ring, centres) -> float:
    """:func:`cone_confidence` for rings found from the point order, where a laser's cone may be
    bent by parallax: each ring's elevation is fitted as ``a + b / h`` (a laser whose origin
    sits off the frame's, as the HDL-64E's do), and a return is on its cone when it lies
    within a third of the local gap of that fit."""
    pick = np.flatnonzero(sweep.returns & (sweep.h > 1.0))
    n = max(int(ring[pick].max()) + 1 if len(pick) else 0, len(centres))
    if not len(pick) or n < 2:
        return 0.0
    pick = spread_sample(pick)
    x = 1.0 / np.maximum(sweep.h[pick], 1e-3)
    return _fit_share(ring[pick], slice(None), x, sweep.elevation_at(pick), n)[0]

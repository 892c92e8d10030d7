"""Point-cloud readers and writers.

One in-memory type, :class:`PointCloud`, and two entry points, :func:`read_points` and
:func:`write_points`, for the formats perception engineers have on disk:

=============  ==================  =================================================
format name    suffix              layout
=============  ==================  =================================================
``kitti``      ``.bin``            float32 records ``x y z reflectance``
``nuscenes``   ``.pcd.bin``        float32 records ``x y z intensity ring``
``pcd``        ``.pcd``            PCL PCD v0.7, DATA ascii / binary / binary_compressed
``npy``        ``.npy``            float array (N, 3), (N, 4) or (N, 5), columns as nuScenes
``npz``        ``.npz``            arrays ``xyz`` [, ``intensity``, ``ring``, ``time``]
=============  ==================  =================================================

No-returns follow one convention whatever the format: a point at the origin (0, 0, 0), as
organised PCD clouds and the simulator store them. nuScenes stores a no-return as the sensor's
own position at its firing time, carried into the sweep's frame by the ego-motion compensation:
such points lie on the short path the sensor travelled during the sweep (within 0.5 m of the
origin). The ``.pcd.bin`` reader moves the points on that path to the origin, keeping every slot,
and leaves every other point as it is: real returns within 0.5 m exist (the ego vehicle's roof in
nuScenes' own sweeps, near objects seen by other sensors written in this format).

Every malformed input raises :class:`PointCloudError` (a ``ValueError``) whose message names the
file and the problem. Points with a NaN or infinite coordinate are dropped on read (their count is
kept in ``PointCloud.num_dropped`` and logged at INFO level, never warned), or rejected with
``strict=True``.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import zipfile
from pathlib import Path

import numpy as np
import pypcd4

__all__ = [
    "FORMATS",
    "PointCloud",
    "PointCloudError",
    "infer_format",
    "list_scan_files",
    "read_points",
    "write_points",
]

logger = logging.getLogger(__name__)

FORMATS = ("kitti", "nuscenes", "pcd", "npy", "npz")

# PCD field names that carry the optional per-point attributes, in order of preference.
_PCD_INTENSITY = ("intensity", "reflectance", "i")
_PCD_RING = ("ring", "laser_id", "channel")
_PCD_TIME = ("time", "t", "timestamp")


class PointCloudError(ValueError):
    """A point-cloud file or array is malformed; the message names the file and the reason."""

    def __init__(self, path: os.PathLike | str | None, reason: str):
        self.path = None if path is None else str(path)
        self.reason = reason
        super().__init__(reason if path is None else f"{path}: {reason}")


@dataclasses.dataclass(frozen=True)
class PointCloud:
    """One lidar sweep.

    Attributes:
      xyz: float32 (N, 3), metres in the sensor frame.
      intensity: optional float32 (N,), as the sensor reports it (nuScenes 0-255, KITTI 0-1).
      ring: optional int32 (N,), laser index (0 = lowest beam for nuScenes and the simulator).
      time: optional float32 (N,), seconds since the start of the sweep.
      num_dropped: how many points the reader dropped because a coordinate was NaN or infinite.
    """

    xyz: np.ndarray
    intensity: np.ndarray | None = None
    ring: np.ndarray | None = None
    time: np.ndarray | None = None
    num_dropped: int = dataclasses.field(default=0, compare=False)

    def __post_init__(self):
        xyz = np.asarray(self.xyz)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise PointCloudError(None, f"xyz must have shape (N, 3), got {xyz.shape}")
        object.__setattr__(self, "xyz", np.ascontiguousarray(xyz, dtype=np.float32))
        n = xyz.shape[0]
        for name, dtype in (("intensity", np.float32), ("ring", np.int32), ("time", np.float32)):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value)
            if value.shape != (n,):
                raise PointCloudError(None, f"{name} must have shape ({n},), got {value.shape}")
            object.__setattr__(self, name, np.ascontiguousarray(value, dtype=dtype))

    def __len__(self) -> int:
        return self.xyz.shape[0]

    def select(self, keep: np.ndarray) -> PointCloud:
        """Returns the sub-cloud of the points where the boolean (N,) mask `keep` is true."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (len(self),):
            raise ValueError(f"mask must have shape ({len(self)},), got {keep.shape}")
        return PointCloud(
            xyz=np.compress(keep, self.xyz, axis=0),  # a boolean row mask is slower
            intensity=None if self.intensity is None else self.intensity[keep],
            ring=None if self.ring is None else self.ring[keep],
            time=None if self.time is None else self.time[keep],
        )


# The scan files this package reads: suffix -> format, the longer suffix first. The one list.
SUFFIXES = {".pcd.bin": "nuscenes", ".bin": "kitti", ".pcd": "pcd", ".npy": "npy", ".npz": "npz"}
SUFFIX_TEXT = ".bin (KITTI), .pcd.bin (nuScenes), .pcd, .npy or .npz"


def infer_format(path: os.PathLike | str) -> str:
    """Returns the format name for a file name, from its suffix (:data:`SUFFIXES`).

    Raises:
      PointCloudError: the suffix is not one of the known ones.
    """
    name = Path(path).name.lower()
    for suffix, fmt in SUFFIXES.items():
        if name.endswith(suffix):
            return fmt
    raise PointCloudError(path, f"unknown suffix; expected {SUFFIX_TEXT}")


def is_scan_file(path: os.PathLike | str) -> bool:
    """Whether `path` is a file with one of :data:`SUFFIXES`."""
    path = Path(path)
    return path.is_file() and path.name.lower().endswith(tuple(SUFFIXES))


def list_scan_files(root: os.PathLike | str) -> list[str]:
    """The scan files below `root` (recursive, any suffix of :data:`SUFFIXES`), as paths
    relative to it, sorted.

    Raises:
      ValueError: `root` is a file or missing, or holds no scan file.
    """
    root = Path(root)
    if root.is_file():
        raise ValueError(f"{root} is a file, not a scan directory")
    if not root.is_dir():
        raise ValueError(f"scan directory {root} does not exist")
    ids = [p.relative_to(root).as_posix() for p in sorted(root.rglob("*")) if is_scan_file(p)]
    if not ids:
        raise ValueError(f"no point-cloud files ({SUFFIX_TEXT}) under {root}")
    return ids


def _check_format(path, format: str | None) -> str:
    fmt = infer_format(path) if format is None else format
    if fmt not in FORMATS:
        raise PointCloudError(path, f"unknown format {fmt!r}; expected one of {FORMATS}")
    return fmt


def read_points(
    path: os.PathLike | str, format: str | None = None, *, strict: bool = False
) -> PointCloud:
    """Reads one sweep from disk.

    Args:
      path: the file.
      format: one of :data:`FORMATS`; inferred from the suffix when None.
      strict: raise on NaN/Inf coordinates instead of dropping those points.

    Returns:
      The sweep, with `num_dropped` set to the number of non-finite points dropped.

    Raises:
      PointCloudError: the file is missing, empty, truncated or otherwise malformed.
    """
    path = Path(path)
    if path.is_dir():
        raise PointCloudError(path, "is a directory, not a point-cloud file")
    fmt = _check_format(path, format)
    if not path.is_file():
        raise PointCloudError(path, "no such file")
    if path.stat().st_size == 0:
        raise PointCloudError(path, "file is empty")
    if fmt == "kitti":
        cloud = _from_columns(path, _read_records(path, 4))
    elif fmt == "nuscenes":
        cloud = _nuscenes_no_returns(_from_columns(path, _read_records(path, 5)))
    elif fmt == "pcd":
        cloud = _read_pcd(path)
    elif fmt == "npy":
        cloud = _from_columns(path, _load_numpy(path, np.load, "array"))
    else:
        cloud = _read_npz(path)
    return _drop_nonfinite(path, cloud, strict)


_NUSCENES_PATH_M = 0.5  # the sensor travels less than this in one sweep (0.05 s)
# How far a placeholder may lie from the line fitted to the path: float rounding (0.3 mm in the
# shared nuScenes sweep) and the bend of a turning vehicle's path over 0.05 s (under 2 mm).
_NUSCENES_PATH_TOL_M = 0.003


def _nuscenes_no_returns(cloud: PointCloud) -> PointCloud:
    """nuScenes' no-return placeholders moved to the origin; every other point kept.

    A placeholder is the sensor's position at its firing time in the sweep's frame, so the
    placeholders of one firing repeat one point exactly, and all of them lie on the sensor's
    path, a segment under 0.5 m long that ends at the origin. The path is the line through the
    origin fitted to the points within 0.5 m that another point repeats exactly; it is taken
    only when those repeats lie on it, at three or more places on one side of the origin (real
    returns do not stack along one ray from the sensor). The points within 0.5 m and within
    3 mm of the path move to the origin, and so do the points within 3 mm of the origin, which
    no lidar returns from (a vehicle standing still).
    """
    xyz = cloud.xyz.astype(np.float64)
    distance = np.linalg.norm(xyz, axis=1)
    near = np.flatnonzero(distance < _NUSCENES_PATH_M)
    placeholder = distance < _NUSCENES_PATH_TOL_M
    places, counts = np.unique(xyz[near], axis=0, return_counts=True)
    repeated = places[(counts > 1) & (np.linalg.norm(places, axis=1) >= _NUSCENES_PATH_TOL_M)]
    if len(repeated) >= 3:
        direction = np.linalg.svd(repeated, full_matrices=False)[2][0]
        direction *= np.sign(np.sum(repeated @ direction))
        if np.all(_on_ray(repeated, direction)):
            placeholder[near] |= _on_ray(xyz[near], direction)
    if not placeholder.any():
        return cloud
    moved = cloud.xyz.copy()
    moved[placeholder] = 0.0
    return dataclasses.replace(cloud, xyz=moved)


def _on_ray(points: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """bool (N,): the points within the path tolerance of the ray from the origin along the
    unit vector `direction`."""
    along = points @ direction
    off = np.linalg.norm(points - along[:, None] * direction, axis=1)
    return (off <= _NUSCENES_PATH_TOL_M) & (along > -_NUSCENES_PATH_TOL_M)


def _read_records(path: Path, width: int) -> np.ndarray:
    # The byte size, not the float count: np.fromfile silently drops a partial float.
    if path.stat().st_size % (4 * width):
        raise PointCloudError(
            path,
            f"size {path.stat().st_size} bytes is not a multiple of the {4 * width}-byte record "
            f"({width} float32 per point); the file is truncated or not this format",
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, width)


def _load_numpy(path: Path, loader, what: str):
    try:
        return loader(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as error:
        raise PointCloudError(path, f"cannot read {what}: {error}") from error


def _from_columns(path: Path, array: np.ndarray) -> PointCloud:
    """Builds a cloud from columns x y z [intensity [ring]]."""
    array = np.asarray(array)
    if array.ndim != 2 or array.shape[1] not in (3, 4, 5):
        raise PointCloudError(
            path, f"expected an array of shape (N, 3), (N, 4) or (N, 5), got {array.shape}"
        )
    if not np.issubdtype(array.dtype, np.number):
        raise PointCloudError(path, f"expected a numeric array, got dtype {array.dtype}")
    ring = None
    if array.shape[1] == 5:
        ring_f = array[:, 4]
        if (
            not np.all(np.isfinite(ring_f))
            or np.any(ring_f != np.round(ring_f))
            or (ring_f.size and ring_f.min() < 0)
        ):
            raise PointCloudError(path, "ring column (5th) holds non-integer or negative values")
        ring = ring_f.astype(np.int32)
    return PointCloud(
        xyz=array[:, :3],
        intensity=array[:, 3] if array.shape[1] >= 4 else None,
        ring=ring,
    )


def _read_npz(path: Path) -> PointCloud:
    with _load_numpy(path, np.load, "archive") as archive:
        if "xyz" not in archive.files:
            raise PointCloudError(path, f"archive has no 'xyz' array (it has {archive.files})")
        fields = {
            name: archive[name]
            for name in ("xyz", "intensity", "ring", "time")
            if name in archive.files
        }
    try:
        return PointCloud(**fields)
    except PointCloudError as error:
        raise PointCloudError(path, error.reason) from error


def _pick_field(names: tuple[str, ...], candidates: tuple[str, ...]) -> str | None:
    return next((c for c in candidates if c in names), None)


def _read_pcd(path: Path) -> PointCloud:
    try:
        with path.open("rb") as f:
            pcd = pypcd4.PointCloud.from_fileobj(f)
    except Exception as error:  # pypcd4 raises bare ValueError/KeyError/struct.error alike
        # Its pydantic errors span a dozen lines with links: keep the first line.
        first = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise PointCloudError(
            path, f"malformed PCD (not a PCL PCD v0.7 file?): {type(error).__name__}: {first}"
        ) from error
    meta = pcd.metadata
    data = np.atleast_1d(pcd.pc_data)  # numpy's ascii reader returns a 0-d array for one row
    if len(data) != meta.points:
        raise PointCloudError(
            path, f"header declares {meta.points} points but the data holds {len(data)}"
        )
    names = tuple(meta.fields)
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise PointCloudError(path, f"PCD lacks field(s) {missing}; fields are {names}")
    xyz = np.stack([data[c] for c in "xyz"], axis=1)
    optional = {}
    for key, candidates in (
        ("intensity", _PCD_INTENSITY),
        ("ring", _PCD_RING),
        ("time", _PCD_TIME),
    ):
        name = _pick_field(names, candidates)
        if name is not None:
            optional[key] = data[name]
    return PointCloud(xyz=xyz, **optional)


def _drop_nonfinite(path: Path, cloud: PointCloud, strict: bool) -> PointCloud:
    finite = np.all(np.isfinite(cloud.xyz), axis=1)
    bad = int(np.count_nonzero(~finite))
    if bad == 0:
        return cloud
    if strict:
        raise PointCloudError(path, f"{bad} point(s) have NaN or infinite coordinates")
    logger.info("%s: dropped %d point(s) with NaN or infinite coordinates", path, bad)
    return dataclasses.replace(cloud.select(finite), num_dropped=bad)


_PCD_ENCODINGS = {
    "ascii": pypcd4.Encoding.ASCII,
    "binary": pypcd4.Encoding.BINARY,
    "binary_compressed": pypcd4.Encoding.BINARY_COMPRESSED,
}


def write_points(
    path: os.PathLike | str,
    cloud: PointCloud,
    format: str | None = None,
    *,
    pcd_data: str = "binary_compressed",
) -> None:
    """Writes one sweep.

    KITTI keeps xyz and intensity (zeros when absent); nuScenes needs `ring`; ``.npy`` keeps
    the nuScenes columns that exist; PCD and ``.npz`` keep every field. The file appears
    atomically (written beside, then renamed), so a reader never sees a torn file.

    Args:
      path: destination file.
      cloud: the sweep.
      format: one of :data:`FORMATS`; inferred from the suffix when None.
      pcd_data: PCD DATA encoding, ``ascii``, ``binary`` or ``binary_compressed``. Note that
        pypcd4 writes ``binary`` instead when LZF cannot shrink the data.
    """
    fmt = _check_format(path, format)
    path = Path(path)
    n = len(cloud)
    intensity = np.zeros(n, np.float32) if cloud.intensity is None else cloud.intensity
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        if fmt == "kitti":
            np.column_stack([cloud.xyz, intensity]).astype("<f4").tofile(tmp)
        elif fmt == "nuscenes":
            if cloud.ring is None:
                raise PointCloudError(path, "the nuScenes format needs a ring field")
            np.column_stack([cloud.xyz, intensity, cloud.ring]).astype("<f4").tofile(tmp)
        elif fmt == "npy":
            columns = [cloud.xyz]
            if cloud.intensity is not None or cloud.ring is not None:
                columns.append(intensity[:, None])
            if cloud.ring is not None:
                columns.append(cloud.ring[:, None])
            with tmp.open("wb") as f:
                np.save(f, np.concatenate(columns, axis=1).astype(np.float32))
        elif fmt == "npz":
            fields = {
                k: getattr(cloud, k)
                for k in ("xyz", "intensity", "ring", "time")
                if getattr(cloud, k) is not None
            }
            with tmp.open("wb") as f:
                np.savez(f, **fields)
        else:
            _write_pcd(tmp, cloud, pcd_data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_pcd(path: Path, cloud: PointCloud, data: str) -> None:
    if data not in _PCD_ENCODINGS:
        raise ValueError(f"pcd_data must be one of {tuple(_PCD_ENCODINGS)}, got {data!r}")
    columns = [cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]]
    fields, types = ["x", "y", "z"], [np.float32] * 3
    for name, dtype in (("intensity", np.float32), ("ring", np.uint16), ("time", np.float32)):
        value = getattr(cloud, name)
        if value is not None:
            columns.append(value.astype(dtype))
            fields.append(name)
            types.append(dtype)
    pcd = pypcd4.PointCloud.from_points(columns, fields, types)
    with path.open("wb") as f:
        pcd.save(f, encoding=_PCD_ENCODINGS[data])

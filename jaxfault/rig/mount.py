"""How a rig's unit sits on its vehicle: :class:`Mount` (tilt, upside down, height above the
ground), measured from a normal sweep and its ring layout by :func:`measure_mount`."""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.grid import returns_mask
from jaxfault.rings import RingLayout, off_z_deg

__all__ = ["Mount", "measure_mount"]


@dataclasses.dataclass(frozen=True)
class Mount:
    """How the unit sits on the vehicle.

    Attributes:
      rotation: (3, 3) the turn that brings the spin axis onto z (None: level).
      tilt_deg: angle between the spin axis and the frame's z, degrees.
      upside_down: the unit hangs upside down (the ground lies above its lasers' cones).
      height: the optical centre above the ground, metres (None where no ground was seen).
    """

    rotation: np.ndarray | None = None
    tilt_deg: float = 0.0
    upside_down: bool = False
    height: float | None = None


def measure_mount(xyz, layout: RingLayout | None, min_range: float) -> Mount:
    """Tilt from the layout's turn; upside down and height from the ground, taken as the most
    populated 0.1 m height band of the returns 4-30 m out horizontally and at least 0.3 m off
    the lasers' plane: below the unit on an upright mount, above it on an upside-down one.
    What the scene suggests (a low ceiling can outnumber the floor): reported, not judged by.

    Args:
      xyz: (N, 3) one normal sweep, metres, in the frame its file holds it.
      layout: its ring layout (its ``rotation`` turns the spin axis onto z), or None.
      min_range: returns nearer than this (metres) are no-returns.

    Returns:
      A :class:`Mount` (height None where fewer than 100 returns lie in the band).
    """
    xyz = np.asarray(xyz, np.float64)
    rotation = None if layout is None or layout.rotation is None else np.asarray(layout.rotation)
    tilt = 0.0
    if rotation is not None:
        xyz = xyz @ rotation.T
        tilt = off_z_deg(rotation[2, 2])
    keep = returns_mask(xyz, min_range)
    horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
    band = keep & (horizontal > 4.0) & (horizontal < 30.0) & (np.abs(xyz[:, 2]) < 4.0)
    if np.count_nonzero(band) < 100:
        return Mount(rotation, tilt)
    z = xyz[band, 2]
    edges = np.arange(0.3, 4.05, 0.1)  # nearer than 0.3 m to the lasers' plane: the horizon
    below, _ = np.histogram(-z, bins=edges)
    above, _ = np.histogram(z, bins=edges)
    flipped = above.max() > below.max()
    counts = above if flipped else below
    if counts.max() < 50:
        return Mount(rotation, tilt)
    peak = int(counts.argmax())
    height = 0.5 * (edges[peak] + edges[peak + 1])
    return Mount(rotation, tilt, upside_down=bool(flipped), height=float(height))

"""Reachable-space approximation of the arm (thesis 3.1.1, fig. 3.4).

The space is a union of spheres (centre p_i, radius r_i) minus a set of excluded spheres
(the arm's own body around the shoulder), above a floor plane z > z_floor, all in frame g.
As in the thesis it bounds the flange *position* only, not its orientation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the config builds a ReachableSpace to check spot_position_m
    from duav.strategy.config import StrategyConfig

_EPS_M = 1e-6


@dataclass(frozen=True)
class ReachableSpace:
    """Union of spheres minus excluded spheres above a floor.

    Parameters
    ----------
    centers_m : (N, 3) centres of the reachable spheres in g.
    radii_m : (N,) their radii.
    ex_centers_m : (K, 3) centres of the excluded spheres (K may be 0).
    ex_radii_m : (K,) their radii.
    floor_z_m : points must have z > floor_z_m.
    """

    centers_m: np.ndarray
    radii_m: np.ndarray
    ex_centers_m: np.ndarray
    ex_radii_m: np.ndarray
    floor_z_m: float

    def __post_init__(self) -> None:
        # the spheres as floats, for the one-point path of signed_margin (a step asks for a
        # few single points: the broadcasting below costs ~10x the arithmetic there)
        def rows(c: np.ndarray, r: np.ndarray) -> tuple[tuple[float, float, float, float], ...]:
            return tuple((*map(float, ci), float(ri)) for ci, ri in
                         zip(np.asarray(c, float).reshape(-1, 3), np.asarray(r, float).ravel(),
                             strict=True))

        object.__setattr__(self, "_in", rows(self.centers_m, self.radii_m))
        object.__setattr__(self, "_ex", rows(self.ex_centers_m, self.ex_radii_m))

    @staticmethod
    def from_config(cfg: StrategyConfig) -> ReachableSpace:
        c = np.array([s.center_m for s in cfg.reach_spheres], dtype=float).reshape(-1, 3)
        r = np.array([s.radius_m for s in cfg.reach_spheres], dtype=float)
        ec = np.array([s.center_m for s in cfg.reach_exclude], dtype=float).reshape(-1, 3)
        er = np.array([s.radius_m for s in cfg.reach_exclude], dtype=float)
        return ReachableSpace(c, r, ec, er, float(cfg.reach_floor_z_m))

    def signed_margin(self, p_m: np.ndarray) -> np.ndarray:
        """Distance-like margin of points inside the space (> 0 inside, < 0 outside).

        Parameters
        ----------
        p_m : (3,) or (M, 3) points in g.

        Returns
        -------
        float array of shape () or (M,): the smallest of (largest sphere slack,
        every exclusion slack, floor slack).  Non-finite points give -inf.
        """
        p = np.asarray(p_m, dtype=float)
        single = p.ndim == 1
        if single and p.shape == (3,) and self._in:
            return np.float64(self._margin_one(*p.tolist()))
        P = p.reshape(-1, 3)
        d_in = np.linalg.norm(P[:, None, :] - self.centers_m[None], axis=2)
        m = np.max(self.radii_m[None] - d_in, axis=1)
        if len(self.ex_radii_m):
            d_ex = np.linalg.norm(P[:, None, :] - self.ex_centers_m[None], axis=2)
            m = np.minimum(m, np.min(d_ex - self.ex_radii_m[None], axis=1))
        m = np.minimum(m, P[:, 2] - self.floor_z_m)
        m = np.where(np.all(np.isfinite(P), axis=1), m, -np.inf)
        return m[0] if single else m

    def _margin_one(self, x: float, y: float, z: float) -> float:
        """:meth:`signed_margin` of one point in floats: the same operations in the same
        order as the array path (squares summed x, y, z; one square root), so the same
        result to the bit."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return -math.inf
        m = -math.inf
        for cx, cy, cz, r in self._in:
            dx, dy, dz = x - cx, y - cy, z - cz
            m = max(m, r - math.sqrt(dx * dx + dy * dy + dz * dz))
        for cx, cy, cz, r in self._ex:
            dx, dy, dz = x - cx, y - cy, z - cz
            m = min(m, math.sqrt(dx * dx + dy * dy + dz * dz) - r)
        return min(m, z - self.floor_z_m)

    def contains(self, p_m: np.ndarray, margin_m: float = 0.0) -> bool | np.ndarray:
        """True where the point(s) are inside with at least ``margin_m`` to spare."""
        m = self.signed_margin(p_m)
        if np.ndim(m) == 0:
            return bool(m > margin_m)
        return m > margin_m

    def project(self, p_m: np.ndarray, margin_m: float = 1e-3) -> np.ndarray | None:
        """Closest point of the space (approximately) to ``p_m`` (3,), or None.

        A point already inside is returned unchanged.  Otherwise every sphere gives a
        candidate (clamped into the sphere, pushed out of the exclusions, lifted above the
        floor) and the nearest candidate that is inside wins.
        """
        p = np.asarray(p_m, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            return None
        if self.contains(p, 0.0):
            return p.copy()
        best: np.ndarray | None = None
        best_d = np.inf
        for c, r in zip(self.centers_m, self.radii_m, strict=True):
            q = p.copy()
            for _ in range(3):  # the three clamps can fight: iterate a few times
                d = q - c
                n = float(np.linalg.norm(d))
                if n > r - margin_m:
                    q = c + d * ((r - margin_m) / max(n, _EPS_M))
                for ec, er in zip(self.ex_centers_m, self.ex_radii_m, strict=True):
                    de = q - ec
                    ne = float(np.linalg.norm(de))
                    if ne < er + margin_m:
                        u = de / ne if ne > _EPS_M else np.array([1.0, 0.0, 0.0])
                        q = ec + u * (er + margin_m)
                if q[2] < self.floor_z_m + margin_m:
                    q[2] = self.floor_z_m + margin_m
            if self.contains(q, 0.0):
                dq = float(np.linalg.norm(q - p))
                if dq < best_d:
                    best, best_d = q, dq
        return best

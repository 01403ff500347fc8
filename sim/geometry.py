"""World geometry: circles, convex polygons and wall segments; rays, cones, contacts.

All functions are vectorised with numpy.  Polygons are stored as their edge
segments (plus the vertex list for the inside test); walls are segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocols import fp
from protocols.numeric import wrap_mod


@dataclass
class World:
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # cx, cy, r
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # x1 y1 x2 y2
    segment_owner: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    polygons: list[np.ndarray] = field(default_factory=list)
    names: list[str] = field(default_factory=list)  # one per obstacle, circles first
    circle_owner: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    polygon_owner: list[int] = field(default_factory=list)

    @classmethod
    def build(cls, obstacles: list[dict]) -> World:
        circles, circle_owner, segs, seg_owner = [], [], [], []
        polys, poly_owner, names = [], [], []
        for i, ob in enumerate(obstacles):
            names.append(ob.get("name") or f"{ob['type']}#{i}")
            if ob["type"] == "circle":
                circles.append((ob["x_m"], ob["y_m"], ob["radius_m"]))
                circle_owner.append(i)
            elif ob["type"] == "polygon":
                pts = np.asarray(ob["points_m"], dtype=float)
                polys.append(pts)
                poly_owner.append(i)
                for a, b in zip(pts, np.roll(pts, -1, axis=0), strict=True):
                    segs.append((*a, *b))
                    seg_owner.append(i)
            elif ob["type"] == "wall":
                segs.append((*ob["from_m"], *ob["to_m"]))
                seg_owner.append(i)
        return cls(
            circles=np.asarray(circles, dtype=float).reshape(-1, 3),
            segments=np.asarray(segs, dtype=float).reshape(-1, 4),
            segment_owner=np.asarray(seg_owner, dtype=int),
            polygons=polys,
            names=names,
            circle_owner=np.asarray(circle_owner, dtype=int),
            polygon_owner=poly_owner,
        )

    @property
    def empty(self) -> bool:
        return len(self.circles) == 0 and len(self.segments) == 0

    # -- rays -------------------------------------------------------------------
    def raycast(self, ox: float, oy: float, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Distance along each ray (world angles, rad) to the first surface; inf if none.
        The directions are numpy's cos and sin; the intersections are ``kernel.ray_hits``
        (compiled: 5 us for the stereo camera's 61 rays, against 50 us in numpy)."""
        from . import kernel

        angles = np.asarray(angles, dtype=float)
        out = np.empty(angles.shape)
        kernel.ray_hits(float(ox), float(oy), fp.cos(angles).ravel(), fp.sin(angles).ravel(),
                        self.circles, self.segments, float(max_range), out.reshape(-1))
        return out

    # -- cones ------------------------------------------------------------------
    def cone_range(self, ox: float, oy: float, axis: float, half_angle: float,
                   max_range: float) -> float:
        """Nearest surface point inside the cone (apex at o, world axis angle, half angle)."""
        best = np.inf
        for cx, cy, r in self.circles:
            vx, vy = cx - ox, cy - oy
            d = float(np.hypot(vx, vy))
            if d <= r:
                return 0.0
            off = abs(float(wrap_mod(fp.arctan2(vy, vx) - axis)))
            if off <= half_angle:
                best = min(best, d - r)
                continue
            # the circle may still reach into the cone past its edge
            if off - fp.arcsin(min(1.0, r / d)) < half_angle:
                edge = axis + np.sign(float(wrap_mod(fp.arctan2(vy, vx) - axis))) * half_angle
                best = min(best, _ray_circle(vx, vy, r, edge))
        for x1, y1, x2, y2 in self.segments:
            best = min(best, _cone_segment(x1 - ox, y1 - oy, x2 - ox, y2 - oy, axis, half_angle))
        return best if best <= max_range else np.inf

    def cone_ranges(self, ox: np.ndarray, oy: np.ndarray, axis: np.ndarray, half: float,
                    max_range: float) -> np.ndarray:
        """``cone_range`` for many cones at once (arrays of apexes and axes)."""
        ox, oy, axis = (np.asarray(v, dtype=float) for v in (ox, oy, axis))
        best = np.full(ox.shape, np.inf)
        if len(self.circles):
            vx = self.circles[:, 0][None, :] - ox[:, None]
            vy = self.circles[:, 1][None, :] - oy[:, None]
            r = self.circles[:, 2][None, :]
            d = np.hypot(vx, vy)
            rel = wrap_mod(fp.arctan2(vy, vx) - axis[:, None])
            off = np.abs(rel)
            inside = d <= r
            within = off <= half
            with np.errstate(invalid="ignore", divide="ignore"):
                reach = off - fp.arcsin(np.minimum(1.0, r / np.maximum(d, 1e-12))) < half
            edge = axis[:, None] + np.sign(rel) * half
            ex, ey = fp.cos(edge), fp.sin(edge)
            b = vx * ex + vy * ey
            disc = b * b - (vx * vx + vy * vy - r * r)
            with np.errstate(invalid="ignore"):
                t_edge = b - np.sqrt(np.where(disc >= 0, disc, np.nan))
            t_edge = np.where((disc >= 0) & (t_edge >= 0), t_edge, np.inf)
            dist = np.where(inside, 0.0, np.where(within, d - r, np.where(reach, t_edge, np.inf)))
            best = np.minimum(best, dist.min(axis=1))
        if len(self.segments):
            x1 = self.segments[:, 0][None, :] - ox[:, None]
            y1 = self.segments[:, 1][None, :] - oy[:, None]
            ex = (self.segments[:, 2] - self.segments[:, 0])[None, :]
            ey = (self.segments[:, 3] - self.segments[:, 1])[None, :]
            L2 = np.maximum(ex * ex + ey * ey, 1e-18)
            cands = [np.zeros_like(x1), np.ones_like(x1),
                     np.clip(-(x1 * ex + y1 * ey) / L2, 0.0, 1.0)]
            for sgn in (-1.0, 1.0):
                edge = axis[:, None] + sgn * half
                rx, ry = fp.cos(edge), fp.sin(edge)
                den = rx * ey - ry * ex
                with np.errstate(divide="ignore", invalid="ignore"):
                    u = (x1 * ry - y1 * rx) / den
                cands.append(np.where((np.abs(den) > 1e-12) & (u >= 0) & (u <= 1), u, 0.0))
            u = np.stack(cands, axis=-1)
            px = x1[..., None] + u * ex[..., None]
            py = y1[..., None] + u * ey[..., None]
            d = np.hypot(px, py)
            ang = np.abs(wrap_mod(fp.arctan2(py, px) - axis[:, None, None]))
            ok = (ang <= half + 1e-12) | (d < 1e-12)
            best = np.minimum(best, np.where(ok, d, np.inf).min(axis=(1, 2)))
        return np.where(best <= max_range, best, np.inf)

    def bound(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding circles (centres (n,2), radii (n,)) of every obstacle."""
        cs, rs = [], []
        for cx, cy, r in self.circles:
            cs.append((cx, cy))
            rs.append(r)
        for x1, y1, x2, y2 in self.segments:
            cs.append(((x1 + x2) / 2, (y1 + y2) / 2))
            rs.append(np.hypot(x2 - x1, y2 - y1) / 2)
        return np.asarray(cs, dtype=float).reshape(-1, 2), np.asarray(rs, dtype=float)

    def near(self, x: float, y: float, reach: float) -> bool:
        """Could any obstacle surface be within ``reach`` of (x, y)?"""
        if not hasattr(self, "_bound"):
            self._bound = self.bound()
            c, r = self._bound
            # few obstacles: a plain loop beats numpy's per-call overhead (this runs once
            # per simulator segment)
            self._bound_py = list(zip(c[:, 0].tolist(), c[:, 1].tolist(), r.tolist(),
                                      strict=True)) if len(r) <= 32 else None
        if self._bound_py is not None:
            return any(math.hypot(cx - x, cy - y) - r <= reach for cx, cy, r in self._bound_py)
        c, r = self._bound
        return bool(np.any(np.hypot(c[:, 0] - x, c[:, 1] - y) - r <= reach))

    # -- contacts ---------------------------------------------------------------
    def clearance(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance from each point to the nearest obstacle surface (negative inside), and
        which obstacle (index into ``names``; -1 when the world is empty)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        best = np.full(x.shape, np.inf)
        who = np.full(x.shape, -1, dtype=int)
        if len(self.circles):
            d = np.hypot(x[..., None] - self.circles[:, 0], y[..., None] - self.circles[:, 1])
            d = d - self.circles[:, 2]
            i = d.argmin(axis=-1)
            dm = np.take_along_axis(d, i[..., None], axis=-1)[..., 0]
            upd = dm < best
            best = np.where(upd, dm, best)
            who = np.where(upd, self.circle_owner[i], who)
        if len(self.segments):
            x1, y1, x2, y2 = (self.segments[:, k] for k in range(4))
            ex, ey = x2 - x1, y2 - y1
            L2 = np.maximum(ex * ex + ey * ey, 1e-18)
            px, py = x[..., None] - x1, y[..., None] - y1
            u = np.clip((px * ex + py * ey) / L2, 0.0, 1.0)
            d = np.hypot(px - u * ex, py - u * ey)
            i = d.argmin(axis=-1)
            dm = np.take_along_axis(d, i[..., None], axis=-1)[..., 0]
            upd = dm < best
            best = np.where(upd, dm, best)
            who = np.where(upd, self.segment_owner[i], who)
        for poly, owner in zip(self.polygons, self.polygon_owner, strict=True):
            inside = point_in_convex(poly, x, y)
            best = np.where(inside, -np.abs(best), best)
            who = np.where(inside, owner, who)
        return best, who


def point_in_convex(poly: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (b[:, 0] - a[:, 0]) * (y[..., None] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (
        x[..., None] - a[:, 0])
    return np.all(cross >= 0, axis=-1) | np.all(cross <= 0, axis=-1)


def is_convex(poly: np.ndarray) -> bool:
    a, b, c = poly, np.roll(poly, -1, axis=0), np.roll(poly, -2, axis=0)
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - b[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - b[:, 0])
    return bool(np.all(cross > 0) or np.all(cross < 0))


def _ray_circle(vx: float, vy: float, r: float, angle: float) -> float:
    dx, dy = fp.cos(angle), fp.sin(angle)
    b = vx * dx + vy * dy
    disc = b * b - (vx * vx + vy * vy - r * r)
    if disc < 0:
        return np.inf
    t = b - np.sqrt(disc)
    return float(t) if t >= 0 else np.inf


def _cone_segment(x1: float, y1: float, x2: float, y2: float, axis: float, half: float) -> float:
    """Nearest point of segment (apex at origin) whose bearing is within axis +- half."""
    # candidate parameters: the ends, the foot of the perpendicular, the cone edges
    ex, ey = x2 - x1, y2 - y1
    cands = [0.0, 1.0]
    L2 = ex * ex + ey * ey
    if L2 > 0:
        cands.append(min(1.0, max(0.0, -(x1 * ex + y1 * ey) / L2)))
    for edge in (axis - half, axis + half):
        rx, ry = fp.cos(edge), fp.sin(edge)
        den = rx * ey - ry * ex
        if abs(den) > 1e-12:
            u = (x1 * ry - y1 * rx) / den
            if 0.0 <= u <= 1.0:
                cands.append(u)
    best = np.inf
    for u in cands:
        px, py = x1 + u * ex, y1 + u * ey
        d = float(np.hypot(px, py))
        if d < 1e-12:
            return 0.0
        if abs(float(wrap_mod(fp.arctan2(py, px) - axis))) <= half + 1e-12:
            best = min(best, d)
    return best

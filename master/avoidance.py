"""Obstacle avoidance, Choomuang section 4.4, eqs. (24)-(26).

As written::

    theta_d = theta_r - theta_obs                                   (24)
    theta_avoid = theta_g - theta_obs  if theta_d < 0
                  theta_g + theta_obs  otherwise                    (25)
    theta_error = theta_r - theta_avoid,  d_error = |goal - robot|  (26)

Three readings (``--avoidance``).  ``memory``, the default, is ours and departs from
the paper: every point the camera saw is kept in the world frame, placed by the EKF's
pose (:class:`Memory`), and the master steers for the direction nearest the goal's
whose path keeps the robot's radius and a margin clear of all of them
(docs/controllers.md, "Avoidance that keeps what it saw").  The two below read eqs.
(24)-(26) themselves and steer by the one nearest point of the frame.

Where it behaves oddly (see docs/protocol.md, "avoidance"): read literally with
theta_obs the obstacle's world direction, (25) adds two world directions, so
the result depends on where the x axis points, and for an obstacle to the
right (theta_d > 0) it steers toward the obstacle.  ``mode="literal"`` does
exactly that.  The default ``mode="tangent"`` is our reading: the sign of
(24) picks the side, and (25) is applied to the obstacle direction with
theta_obs read as the clearance angle asin((r + margin) / d), i.e. steer
along the tangent that passes the obstacle at the robot's radius plus a
margin.  Only a point that blocks the way (ahead, closer than the goal,
within the clearance corridor) counts; the last avoidance is held for
``hold_s`` after the point is lost (the camera is blind under 0.5 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.icd import VISION_MAX_RANGE_M, VISION_MIN_RANGE_M
from protocols.numeric import wrap_pi

MIN_RANGE_M, MAX_RANGE_M = VISION_MIN_RANGE_M, VISION_MAX_RANGE_M
MODES = ("memory", "tangent", "literal", "off")




@dataclass
class Obstacle:
    d_m: float
    bearing_rad: float  # robot frame, + left


def nearest(points: np.ndarray) -> Obstacle | None:
    """The nearest detected point within 0.5-6.0 m; None for the paper's (0, 0, 0)."""
    if points is None or len(points) == 0:
        return None
    p = np.asarray(points, dtype=float)[:, :2]
    d = np.hypot(p[:, 0], p[:, 1])
    ok = (d >= MIN_RANGE_M) & (d <= MAX_RANGE_M)
    if not ok.any():
        return None
    i = int(np.argmin(np.where(ok, d, np.inf)))
    return Obstacle(float(d[i]), float(math.atan2(p[i, 1], p[i, 0])))


def literal(theta_r: float, theta_g: float, ob: Obstacle) -> float:
    """Eqs. (24)-(25) as printed, theta_obs the obstacle's world direction."""
    theta_obs = theta_r + ob.bearing_rad
    theta_d = wrap_pi(theta_r - theta_obs)
    return wrap_pi(theta_g - theta_obs) if theta_d < 0 else wrap_pi(theta_g + theta_obs)


class Memory:
    """The obstacle points the camera saw, in the world frame: one per ``cell_m`` square
    (the newest), each placed by the pose the master believed when it was seen.  A point
    is forgotten ``forget_s`` after it was last seen, or once the robot has passed it
    (more than ``behind_m`` behind it), whichever comes first; at most ``max_points``
    (the oldest go first)."""

    def __init__(self, cell_m: float = 0.04, forget_s: float = 30.0, behind_m: float = 0.6,
                 max_points: int = 3000) -> None:
        self.cell, self.forget_s, self.behind = cell_m, forget_s, behind_m
        self.max_points = max_points
        self._cells: dict[tuple[int, int], tuple[float, float, float]] = {}
        self._xy: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self._cells)

    def add(self, t: float, pose: tuple[float, float, float], points: np.ndarray) -> None:
        """A camera frame: ``points`` (forward, left) in the robot frame at ``pose``."""
        if points is None or len(points) == 0:
            return
        p = np.asarray(points, dtype=float)[:, :2]
        d = np.hypot(p[:, 0], p[:, 1])
        p = p[(d >= MIN_RANGE_M) & (d <= MAX_RANGE_M)]
        if not len(p):
            return
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        wx = x + p[:, 0] * c - p[:, 1] * s
        wy = y + p[:, 0] * s + p[:, 1] * c
        cells = self._cells
        for u, v in zip(wx.tolist(), wy.tolist(), strict=True):
            key = (round(u / self.cell), round(v / self.cell))
            cells.pop(key, None)  # the newest last: the dict's order is the age
            cells[key] = (u, v, t)
        while len(cells) > self.max_points:
            del cells[next(iter(cells))]
        self._xy = self._arr = None

    def prune(self, t: float, pose: tuple[float, float, float]) -> None:
        if not self._cells:
            return
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        a = self._array()
        gone = (t - a[:, 2] > self.forget_s) | ((a[:, 0] - x) * c + (a[:, 1] - y) * s
                                                 < -self.behind)
        if gone.any():
            keys = list(self._cells)
            for i in np.nonzero(gone)[0].tolist():
                del self._cells[keys[i]]
            self._xy = self._arr = None

    _arr: np.ndarray | None = None

    def _array(self) -> np.ndarray:
        """The remembered points with their times, (N, 3), in the dict's order."""
        if self._arr is None:
            self._arr = np.array(list(self._cells.values()), dtype=float).reshape(-1, 3)
        return self._arr

    #: a cluster of points no larger than this either way is taken for a whole object
    #: (a crate, a drum) and completed to its bounding box: the camera sees the faces
    #: turned to it, and a robot that passes one corner meets the next unseen
    COMPACT_M = 1.0
    #: points nearer each other than this belong to one cluster
    LINK_M = 0.12

    def points(self) -> np.ndarray:
        """Every remembered point and the completions of compact clusters, (N, 2), world
        frame."""
        if self._xy is None:
            seen = self._array()[:, :2]
            self._xy = np.concatenate([seen, *self._completions()]) if len(seen) else seen
        return self._xy

    def _completions(self) -> list[np.ndarray]:
        """Each compact cluster's bounding box, its edges every cell.  Clusters are the
        connected cells of a coarser grid (``LINK_M``), so that a few hundred points cost
        a fraction of a millisecond."""
        coarse: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for u, v, _ in self._cells.values():
            coarse.setdefault((math.floor(u / self.LINK_M), math.floor(v / self.LINK_M)),
                              []).append((u, v))
        left = set(coarse)
        out = []
        while left:
            start = left.pop()
            todo, members = [start], [start]
            while todo:
                kx, ky = todo.pop()
                for dx in (-1, 0, 1):
                    for dy in (-1, 0, 1):
                        k = (kx + dx, ky + dy)
                        if k in left:
                            left.discard(k)
                            todo.append(k)
                            members.append(k)
            if sum(len(coarse[k]) for k in members) < 3:
                continue
            pts = np.array([p for k in members for p in coarse[k]])
            (x0, y0), (x1, y1) = pts.min(axis=0), pts.max(axis=0)
            if x1 - x0 > self.COMPACT_M or y1 - y0 > self.COMPACT_M:
                continue  # a wall, a corridor's side: no box around it
            nx = max(2, int((x1 - x0) / self.cell) + 1)
            ny = max(2, int((y1 - y0) / self.cell) + 1)
            xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
            out.append(np.concatenate([
                np.stack([xs, np.full(nx, y0)], 1), np.stack([xs, np.full(nx, y1)], 1),
                np.stack([np.full(ny, x0), ys], 1), np.stack([np.full(ny, x1), ys], 1)]))
        return out


class Avoidance:
    #: the directions tried, either side of the goal's (rad), nearest first
    STEP = math.radians(4.0)
    SPAN = math.radians(150.0)
    #: the narrow margin where the full one finds no way (m)
    NARROW_M = 0.05
    #: how far ahead a blocked way makes the robot turn on the spot (m)
    BRAKE_M = 0.35
    #: the ways tried while driving: within this of the heading (the camera's 30 deg
    #: half-field and a turn's worth beside it)
    WINDOW = math.radians(45.0)

    def __init__(self, mode: str = "memory", radius_m: float = 0.17,
                 margin_m: float | None = None, hold_s: float = 1.0,
                 lookahead_m: float = 1.2) -> None:
        """``margin_m``: beyond the robot's radius; by default 0.15 m on the nearest point
        (tangent, literal) and 0.20 m on the remembered ones (memory: their places carry
        the EKF's error, and a face the camera never saw lies beyond them)."""
        if margin_m is None:
            margin_m = 0.20 if mode == "memory" else 0.15
        if mode not in MODES:
            raise ValueError(f"unknown avoidance mode {mode!r}: one of {', '.join(MODES)}")
        self.mode = mode
        self.radius = radius_m
        self.clear = radius_m + margin_m
        self.blocked = False
        self.hold_s = hold_s
        self.lookahead = lookahead_m
        self._held: tuple[float, float] | None = None  # (until time, theta_avoid)
        self.active = False
        self.memory = Memory()
        self._side = 0.0  # the side of the last detour: +1 left of the goal's direction
        k = np.arange(1, int(self.SPAN / self.STEP) + 1) * self.STEP
        self._offsets = np.stack([k, -k], axis=1).ravel()  # +4, -4, +8, -8 ... deg
        self._cos = np.array([math.cos(o) for o in self._offsets.tolist()])
        self._sin = np.array([math.sin(o) for o in self._offsets.tolist()])
        #: every decision: (t, the nearest point seen (m, bearing rad) or None, remembered
        #: points, the goal's direction, the direction chosen), when ``keep_history``
        self.keep_history = False
        self.history: list[tuple[float, tuple[float, float] | None, int, float, float]] = []

    def observe(self, t: float, pose: tuple[float, float, float], points: np.ndarray) -> None:
        """A new camera frame, seen from ``pose`` (the EKF's)."""
        if self.mode == "memory":
            self.memory.add(t, pose, points)

    def _units(self, theta: float, offsets: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Unit vectors of ``theta`` plus each offset (the offsets' own when None is given:
        theta alone), by the angle sum from the C library's cos and sin of each part: the
        same bits on every host, and no array call into numpy's vector kernels (the
        master in real time imports no numba either; docs/testing.md, "Determinism")."""
        c, s = math.cos(theta), math.sin(theta)
        if offsets is None:
            return np.array([c]), np.array([s])
        return c * self._cos - s * self._sin, s * self._cos + c * self._sin

    def _clearance(self, rel: np.ndarray, units: tuple[np.ndarray, np.ndarray],
                   look: float) -> np.ndarray:
        """For each direction (its unit vector), the least distance from a remembered point
        ahead on it to the path of length ``look`` (inf where none is ahead)."""
        ux, uy = units
        along = rel[:, 0, None] * ux + rel[:, 1, None] * uy  # (N, M)
        ahead = along > 0.0
        u = np.minimum(along, look)
        dx = rel[:, 0, None] - u * ux
        dy = rel[:, 1, None] - u * uy
        d = np.where(ahead, np.hypot(dx, dy), np.inf)
        return d.min(axis=0) if len(rel) else np.full(len(ux), np.inf)

    def _by_memory(self, t: float, x: float, y: float, th: float, theta_g: float,
                   d_goal: float) -> float:
        self.memory.prune(t, (x, y, th))
        self.blocked = False
        pts = self.memory.points()
        if not len(pts):
            self._side = 0.0
            return theta_g
        rel = pts - (x, y)
        rel = rel[np.hypot(rel[:, 0], rel[:, 1]) < d_goal + self.clear]  # not past the goal
        look = min(d_goal, self.lookahead)
        to_goal = (self._clearance(rel, self._units(theta_g), look)[0] if len(rel)
                   else math.inf)
        # the goal's own way: clear by the full margin, or, the last half metre, by the
        # narrow one (a goal beside an obstacle is reached, not circled)
        if to_goal >= self.clear or (d_goal < 0.5 and to_goal >= self.radius + self.NARROW_M):
            self._side = 0.0
            return theta_g
        self.active = True
        # the full margin over the whole look-ahead where the way allows it; then shorter
        # looks (a bending corridor), then a narrow margin; each on the side already
        # taken first (no dithering between two gaps); else the widest way there is.
        # A robot already nearer a point than a margin asks may still go where it gets no
        # nearer (along a wall it brushes), never nearer.
        now = float(np.min(np.hypot(rel[:, 0], rel[:, 1]))) - 0.01
        # only where the camera has looked lately: within ``WINDOW`` of the heading (a way
        # outside it may be a wall the camera never saw, or saw under its 0.5 m)
        all_offs = self._offsets
        dirs_all = theta_g + all_offs
        units = self._units(theta_g, all_offs)
        in_view = np.abs(np.remainder(dirs_all - th + math.pi, 2 * math.pi) - math.pi
                         ) <= self.WINDOW
        same = (np.sign(all_offs) == self._side) if self._side else None
        near = rel[np.hypot(rel[:, 0], rel[:, 1]) < look + self.clear]  # all that can matter
        found = None
        cache: dict[float, np.ndarray] = {}
        for window in (True, False):
            for ahead in dict.fromkeys((look, min(look, 0.6), min(look, self.BRAKE_M))):
                if ahead not in cache:
                    cache[ahead] = self._clearance(near, units, ahead)
                clear_all = cache[ahead]
                for need in (min(self.clear, now), min(self.radius + self.NARROW_M, now)):
                    ok_all = clear_all >= need
                    if window:
                        ok_all &= in_view
                    for mask in ((same,) if same is not None else ()) + (None,):
                        ok = np.nonzero(ok_all if mask is None else ok_all & mask)[0]
                        if len(ok):
                            found = (all_offs, clear_all, int(ok[0]))
                            break
                    if found:
                        break
                if found:
                    break
            if found:
                break
        turn_first = found is None or not bool(in_view[found[2]])
        if found is None:  # no way at all: the widest, turned to on the spot
            clear_all = self._clearance(near, units, min(look, self.BRAKE_M))
            found = (all_offs, clear_all, int(np.argmax(clear_all)))
        offs, clear, i = found
        dirs = theta_g + offs
        self._side = float(np.sign(offs[i]))
        out = wrap_pi(float(dirs[i]))
        # the way the robot is heading now, the next ``brake_m``: blocked, it turns on
        # the spot (``blocked``) before it drives on
        ahead = self._clearance(rel, self._units(th), self.BRAKE_M)[0]
        self.blocked = turn_first or ahead < min(self.radius + self.NARROW_M, now)
        return out

    def blocking(self, ob: Obstacle | None, d_goal: float) -> Obstacle | None:
        if ob is None:
            return None
        ahead = math.cos(ob.bearing_rad) * ob.d_m
        lateral = abs(math.sin(ob.bearing_rad) * ob.d_m)
        if ahead <= 0 or ob.d_m >= d_goal or lateral > self.clear:
            return None
        return ob

    _pose: tuple[float, float, float] | None = None

    def theta_avoid(self, t: float, theta_r: float, theta_g: float, ob: Obstacle | None,
                    d_goal: float, xy: tuple[float, float] | None = None) -> float:
        """The direction to steer for (world, rad): the goal, or around an obstacle.
        ``xy``: the robot's position (the EKF's), which ``memory`` needs."""
        if xy is not None:
            self._pose = (xy[0], xy[1], theta_r)
        out = self._theta_avoid(t, theta_r, theta_g, ob, d_goal)
        if self.keep_history:
            self.history.append((t, None if ob is None else (ob.d_m, ob.bearing_rad),
                                 len(self.memory), theta_g, out))
        return out

    def _theta_avoid(self, t: float, theta_r: float, theta_g: float, ob: Obstacle | None,
                     d_goal: float) -> float:
        self.active = False
        if self.mode == "off":
            return theta_g
        if self.mode == "memory":
            if self._pose is None:
                raise ValueError("the memory avoidance needs the robot's position (xy)")
            return self._by_memory(t, *self._pose, theta_g, d_goal)
        ob = self.blocking(ob, d_goal)
        if ob is None:
            if self._held is not None and t < self._held[0]:
                self.active = True
                return self._held[1]
            self._held = None
            return theta_g
        self.active = True
        if self.mode == "literal":
            out = literal(theta_r, theta_g, ob)
        else:
            theta_obs_dir = theta_r + ob.bearing_rad
            theta_d = wrap_pi(theta_r - theta_obs_dir)  # (24): < 0 when the obstacle is left
            delta = math.asin(min(1.0, self.clear / ob.d_m))
            out = wrap_pi(theta_obs_dir - delta) if theta_d < 0 else wrap_pi(theta_obs_dir + delta)
        self._held = (t + self.hold_s, out)
        return out

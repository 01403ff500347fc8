"""A small vectorised fuzzy inference engine and the Choomuang controller (section 4.3).

Membership functions are triangles and shoulders given by breakpoints; rules
combine their antecedents with min; the Choomuang paper's defuzzifier is the
weighted average of eq. (23), v = sum_i c_i w_i / sum_i w_i, with c_i the
centre of rule i's output set and w_i its firing strength.  Inputs may be
arrays: every operation is numpy, so a grid of inputs is one call.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from protocols.errors import ConfigError


@dataclass(frozen=True)
class MF:
    """Piecewise-linear membership: ``tri`` (a, b, c), ``left`` (b, c): 1 up to b then 0 at c,
    ``right`` (a, b): 0 up to a then 1 from b, ``trap`` (a, b, c, d) with infinite a or d
    for shoulders."""

    kind: str
    pts: tuple[float, ...]

    def trapezoid(self) -> tuple[float, float, float, float]:
        """The same set as a trapezoid (a, b, c, d); shoulders have infinite sides."""
        if self.kind == "tri":
            a, b, c = self.pts
            return a, b, b, c
        if self.kind == "left":
            b, c = self.pts
            return -np.inf, -np.inf, b, c
        if self.kind == "trap":
            a, b, c, d = self.pts
            return a, b, c, d
        a, b = self.pts
        return a, b, np.inf, np.inf

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.kind == "tri":
            a, b, c = self.pts
            up = np.where(b > a, (x - a) / (b - a if b > a else 1.0), (x >= a).astype(float))
            down = np.where(c > b, (c - x) / (c - b if c > b else 1.0), (x <= c).astype(float))
            return np.clip(np.minimum(up, down), 0.0, 1.0)
        if self.kind == "left":
            b, c = self.pts
            return np.clip((c - x) / (c - b), 0.0, 1.0)
        if self.kind == "trap":
            return SetBank({"m": self})(x)[0]
        if self.kind == "right":
            a, b = self.pts
            return np.clip((x - a) / (b - a), 0.0, 1.0)
        raise ValueError(self.kind)


def tri(a: float, b: float, c: float) -> MF:
    return MF("tri", (a, b, c))


def left(b: float, c: float) -> MF:
    return MF("left", (b, c))


def right(a: float, b: float) -> MF:
    return MF("right", (a, b))


class SetBank:
    """All sets of one input evaluated together: shape (n_sets, *x.shape)."""

    def __init__(self, mfs: Mapping[str, MF]) -> None:
        self.names = list(mfs)
        t = np.array([mfs[n].trapezoid() for n in self.names], dtype=float)
        self.a, self.b, self.c, self.d = (t[:, i] for i in range(4))
        with np.errstate(invalid="ignore"):  # inf - inf on shoulder sides, masked below
            self.rise = np.where(self.b > self.a, self.b - self.a, 1.0)
            self.fall = np.where(self.d > self.c, self.d - self.c, 1.0)
        self.has_rise = np.isfinite(self.a) & (self.b > self.a)
        self.has_fall = np.isfinite(self.d) & (self.d > self.c)
        # the same numbers as Python floats, for the scalar path
        self._py = list(zip(self.a.tolist(), self.b.tolist(), self.c.tolist(), self.d.tolist(),
                            self.rise.tolist(), self.fall.tolist(), self.has_rise.tolist(),
                            self.has_fall.tolist(), strict=True))

    def scalar(self, x: float) -> list[float]:
        """``self(x)`` for one float, in plain Python: the same formulas, without numpy's
        per-call overhead (a control cycle evaluates one input; tested equal to the array
        path)."""
        out = []
        for a, b, c, d, rise, fall, has_rise, has_fall in self._py:
            if (has_rise and x <= a) or (has_fall and x >= d):
                out.append(0.0)  # outside the support: what the formulas give, sooner
                continue
            up = (x - a) / rise if has_rise else (1.0 if x >= b else 0.0)
            down = (d - x) / fall if has_fall else (1.0 if x <= c else 0.0)
            m = up if up < down else down
            out.append(0.0 if m < 0.0 else (1.0 if m > 1.0 else m))
        return out

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        ex = (slice(None),) + (None,) * x.ndim
        with np.errstate(invalid="ignore"):
            up = np.where(self.has_rise[ex], (x - self.a[ex]) / self.rise[ex],
                          np.where(x >= self.b[ex], 1.0, 0.0))
            down = np.where(self.has_fall[ex], (self.d[ex] - x) / self.fall[ex],
                            np.where(x <= self.c[ex], 1.0, 0.0))
        return np.clip(np.minimum(up, down), 0.0, 1.0)


class RuleTable:
    """A two-input rule table: rows are sets of input 1, columns sets of input 2, each cell
    names an output set.  Undefined sets are refused at load with the rule named."""

    def __init__(self, name: str, rows: Mapping[str, MF], cols: Mapping[str, MF],
                 outputs: Mapping[str, float], table: Mapping[str, Sequence[str]],
                 col_order: Sequence[str]) -> None:
        self.name = name
        self.rows, self.cols, self.outputs = dict(rows), dict(cols), dict(outputs)
        self.col_order = list(col_order)
        for c in self.col_order:
            if c not in self.cols:
                raise ConfigError(f"rule base {name}: column set {c!r} is not defined")
        self.rules: list[tuple[str, str, str]] = []
        for r, cells in table.items():
            if r not in self.rows:
                raise ConfigError(f"rule base {name}: row set {r!r} is not defined")
            if len(cells) != len(self.col_order):
                raise ConfigError(f"rule base {name}: row {r} has {len(cells)} cells, "
                                  f"expected {len(self.col_order)}")
            for c, out in zip(self.col_order, cells, strict=True):
                if out not in self.outputs:
                    raise ConfigError(f"rule base {name}: rule IF {r} AND {c} THEN {out}: "
                                      f"output set {out!r} is not defined")
                self.rules.append((r, c, out))
        self._centres = np.array([self.outputs[o] for _, _, o in self.rules])
        self.row_bank, self.col_bank = SetBank(self.rows), SetBank(self.cols)
        self._ri = np.array([self.row_bank.names.index(r) for r, _, _ in self.rules])
        self._ci = np.array([self.col_bank.names.index(c) for _, c, _ in self.rules])
        self._py_rules = list(zip(self._ri.tolist(), self._ci.tolist(), self._centres.tolist(),
                                  strict=True))
        # the rules by antecedent pair, for the scalar path (rules are in row-major order)
        self._by_row: dict[int, list[tuple[int, float]]] = {}
        for ri, ci, centre in self._py_rules:
            self._by_row.setdefault(ri, []).append((ci, centre))

    def defuzz_scalar(self, mu_row: list[float], mu_col: list[float]) -> float:
        """``defuzz(strengths(...))`` for one input pair, in plain Python (eq. 23).  Only
        the rules whose two antecedents both fire are summed, in rule order: the others
        add exact zeros (of 28 rules, one input pair fires four at most)."""
        num = den = 0.0
        for ri, row in self._by_row.items():
            a = mu_row[ri]
            if a <= 0.0:
                continue
            for ci, centre in row:
                b = mu_col[ci]
                if b <= 0.0:
                    continue
                w = a if a < b else b
                num += centre * w
                den += w
        return num / den if den > 0 else 0.0

    def strengths(self, mu_row: np.ndarray, mu_col: np.ndarray) -> np.ndarray:
        """Firing strength of every rule (min of its two antecedents): (n_rules, ...)."""
        return np.minimum(mu_row[self._ri], mu_col[self._ci])

    def defuzz(self, w: np.ndarray) -> np.ndarray:
        den = w.sum(axis=0)
        num = np.tensordot(self._centres, w, axes=1)
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


# -- Choomuang & Afzulpurkar, section 4.3 ---------------------------------------------
THETA_SETS = ["NL", "NM", "NS", "ZE", "PS", "PM", "PL"]
# Fig. 9 ticks -90 -60 -40 -20 0 20 40 60 90 deg: triangles peaking every 20 deg from
# -60 to 60, NL and PL shoulders out to the universe ends at +-90 (our reading).
THETA_MF = {
    "NL": left(-60, -40), "NM": tri(-60, -40, -20), "NS": tri(-40, -20, 0),
    "ZE": tri(-20, 0, 20), "PS": tri(0, 20, 40), "PM": tri(20, 40, 60), "PL": right(40, 60),
}
# Fig. 11 ticks 0..5 m: Z, N, M triangles peaking at 0, 1, 2 m; F a shoulder from 3 m.
DIST_MF = {"Z": left(0.0, 1.0), "N": tri(0.0, 1.0, 2.0), "M": tri(1.0, 2.0, 3.0),
           "F": right(2.0, 3.0)}
# Fig. 10 ticks -100..100 %: output set centres (only centres matter to eq. 23).
SPEED_CENTRES = {"FSBW": -100.0, "BW": -60.0, "SLBW": -30.0, "S": 0.0, "SLFW": 30.0,
                 "FW": 60.0, "FSFW": 100.0}
TABLE3_RIGHT = {
    "Z": ["S", "S", "S", "S", "S", "S", "S"],
    "N": ["FSFW", "FW", "SLFW", "SLFW", "S", "S", "S"],
    "M": ["FSFW", "FW", "FW", "FW", "SLFW", "SLFW", "FW"],
    "F": ["FSFW", "FW", "FW", "FSFW", "SLFW", "SLFW", "FW"],
}
TABLE4_LEFT = {
    "Z": ["S", "S", "S", "S", "S", "S", "S"],
    "N": ["S", "S", "S", "SLBW", "SLBW", "BW", "FSBW"],
    "M": ["BW", "SLBW", "SLBW", "BW", "BW", "BW", "FSBW"],
    "F": ["BW", "SLBW", "SLBW", "FSBW", "BW", "BW", "FSBW"],
}


class ChoomuangFLC:
    """theta_error (deg) and d_error (m) to motor velocities in % (right, left motor-sense).

    The left table is in "backward" terms (the motor is mirrored): a negative
    left value drives the robot forward.  theta_error > 0 turns the robot clockwise.
    """

    name = "choomuang"

    def __init__(self) -> None:
        self.right = RuleTable("table 3 (right motor)", DIST_MF, THETA_MF, SPEED_CENTRES,
                               TABLE3_RIGHT, THETA_SETS)
        self.left = RuleTable("table 4 (left motor)", DIST_MF, THETA_MF, SPEED_CENTRES,
                              TABLE4_LEFT, THETA_SETS)

    def scalar(self, theta_error_deg: float, d_error_m: float) -> tuple[float, float]:
        """One input pair in plain Python (the control cycle's call): (right, left)."""
        th_s = min(max(theta_error_deg, -90.0), 90.0)
        d_s = min(max(d_error_m, 0.0), 5.0)
        mu_d, mu_th = self.right.row_bank.scalar(d_s), self.right.col_bank.scalar(th_s)
        return self.right.defuzz_scalar(mu_d, mu_th), self.left.defuzz_scalar(mu_d, mu_th)

    def __call__(self, theta_error_deg: np.ndarray | float, d_error_m: np.ndarray | float
                 ) -> tuple[np.ndarray | np.float64, np.ndarray | np.float64]:
        if (isinstance(theta_error_deg, float | int) and isinstance(d_error_m, float | int)
                or np.ndim(theta_error_deg) == 0 and np.ndim(d_error_m) == 0):
            right, left = self.scalar(float(theta_error_deg), float(d_error_m))
            return np.float64(right), np.float64(left)
        th = np.clip(theta_error_deg, -90.0, 90.0)
        d = np.clip(d_error_m, 0.0, 5.0)
        mu_d, mu_th = self.right.row_bank(d), self.right.col_bank(th)  # shared by both tables
        w = self.right.strengths(mu_d, mu_th)  # same antecedents in both tables
        return self.right.defuzz(w), self.left.defuzz(w)

"""One vectorised fuzzy engine for every controller: type-1 Mamdani, Sugeno, interval type-2.

Inputs are arrays (any shape); every step is numpy.

* ``Mamdani``: rules AND their antecedents with min, clip their output set
  with min, aggregate with max, defuzzify by the exact centroid of the
  piecewise-linear aggregate on a discretised universe (the integral scikit-fuzzy
  computes), or by the weighted average of set centres (Choomuang eq. 23).
* ``Sugeno``: constant or linear consequents, weighted average of rule outputs.
* ``IntervalType2``: every set has an upper and a lower membership function
  (the footprint of uncertainty: the type-1 set's breakpoints widened and
  narrowed by ``fou`` times its width); a rule fires in [lower, upper]; the
  type reduction is Karnik-Mendel over the rule consequent centres, the
  output the centre of [y_l, y_r].

A rule naming an undefined input or set is refused at load, the rule named.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from protocols.errors import ConfigError

from .fuzzy import MF, SetBank


@dataclass(frozen=True)
class Rule:
    antecedents: tuple[str, ...]  # one set name per input, or "*" for "any"
    consequent: object  # an output set name (Mamdani, IT2) or coefficients (Sugeno)


def _validate(rules: Sequence[Rule], banks: Sequence[SetBank], outputs: Sequence[str] | None,
              name: str) -> tuple[np.ndarray, np.ndarray]:
    idx = np.zeros((len(rules), len(banks)), dtype=int)
    used = np.zeros((len(rules), len(banks)), dtype=bool)
    out = np.zeros(len(rules), dtype=int)
    for r, rule in enumerate(rules):
        text = " AND ".join(rule.antecedents)
        if len(rule.antecedents) != len(banks):
            raise ConfigError(f"{name}: rule IF {text}: {len(rule.antecedents)} antecedents "
                              f"for {len(banks)} inputs")
        for i, (s, bank) in enumerate(zip(rule.antecedents, banks, strict=True)):
            if s == "*":
                continue
            if s not in bank.names:
                raise ConfigError(f"{name}: rule IF {text} THEN {rule.consequent}: input {i} "
                                  f"has no set {s!r} (sets: {', '.join(bank.names)})")
            idx[r, i] = bank.names.index(s)
            used[r, i] = True
        if outputs is not None:
            if rule.consequent not in outputs:
                raise ConfigError(f"{name}: rule IF {text} THEN {rule.consequent}: output set "
                                  f"{rule.consequent!r} is not defined")
            out[r] = list(outputs).index(str(rule.consequent))
    return np.where(used, idx, -1), out


def _strengths(mus: Sequence[np.ndarray], idx: np.ndarray) -> np.ndarray:
    """min over each rule's antecedents: (n_rules, *x.shape)."""
    w = None
    for i, mu in enumerate(mus):
        col = idx[:, i]
        term = np.where((col >= 0)[(...,) + (None,) * (mu.ndim - 1)], mu[np.maximum(col, 0)],
                        1.0)
        w = term if w is None else np.minimum(w, term)
    assert w is not None
    return w


def centroid(universe: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Exact centroid of the piecewise-linear membership ``mu`` (..., U) over ``universe``."""
    x1, x2 = universe[:-1], universe[1:]
    y1, y2 = mu[..., :-1], mu[..., 1:]
    h = x2 - x1
    area = 0.5 * h * (y1 + y2)
    moment = h / 6.0 * (y1 * (2 * x1 + x2) + y2 * (x1 + 2 * x2))
    a = area.sum(axis=-1)
    return moment.sum(axis=-1) / np.maximum(a, np.finfo(float).eps)


class Mamdani:
    def __init__(self, name: str, inputs: Sequence[Mapping[str, MF]],
                 output: Mapping[str, MF], rules: Sequence[Rule], universe: np.ndarray,
                 defuzz: str = "centroid", centres: Mapping[str, float] | None = None) -> None:
        """``centres``: the output set centres for ``defuzz="weighted"`` (default: each set's
        centroid on the universe)."""
        if defuzz not in ("centroid", "weighted"):
            raise ConfigError(f"{name}: defuzzifier {defuzz!r}: centroid or weighted")
        self.name = name
        self.banks = [SetBank(m) for m in inputs]
        self.out_names = list(output)
        self.idx, self.out = _validate(rules, self.banks, self.out_names, name)
        self.universe = np.asarray(universe, dtype=float)
        self.out_mu = np.stack([output[n](self.universe) for n in self.out_names])
        self.out_centre = np.array([centres[n] if centres else float(centroid(self.universe, m))
                                    for n, m in zip(self.out_names, self.out_mu, strict=True)])
        self.defuzz = defuzz

    def strengths(self, *xs: np.ndarray) -> np.ndarray:
        return _strengths([b(x) for b, x in zip(self.banks, xs, strict=True)], self.idx)

    def __call__(self, *xs: np.ndarray) -> np.ndarray:
        w = self.strengths(*xs)  # (R, *shape)
        if self.defuzz == "weighted":
            den = w.sum(axis=0)
            num = np.tensordot(self.out_centre[self.out], w, axes=1)
            return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
        shape = w.shape[1:]
        wf = w.reshape(len(self.out), -1)  # (R, N)
        # max_r min(w_r, mu_o) = min(max_r w_r, mu_o): clip each output set once, by the
        # strongest of its rules
        w_set = np.zeros((len(self.out_names), wf.shape[1]))
        np.maximum.at(w_set, self.out, wf)
        agg = np.minimum(w_set[:, :, None], self.out_mu[:, None, :]).max(axis=0)  # (N, U)
        return centroid(self.universe, agg).reshape(shape)


class Sugeno:
    """Consequents: a constant, or coefficients (c_1 .. c_n, bias) of a linear function."""

    def __init__(self, name: str, inputs: Sequence[Mapping[str, MF]], rules: Sequence[Rule]
                 ) -> None:
        self.name = name
        self.banks = [SetBank(m) for m in inputs]
        self.idx, _ = _validate(rules, self.banks, None, name)
        n = len(self.banks)
        coeffs = []
        for rule in rules:
            c = np.atleast_1d(np.asarray(rule.consequent, dtype=float))
            if c.size == 1:
                c = np.concatenate([np.zeros(n), c])
            if c.size != n + 1:
                raise ConfigError(f"{name}: rule IF {' AND '.join(rule.antecedents)}: a linear "
                                  f"consequent needs {n + 1} coefficients, got {c.size}")
            coeffs.append(c)
        self.coeffs = np.stack(coeffs)  # (R, n+1)

    def __call__(self, *xs: np.ndarray) -> np.ndarray:
        xs = tuple(np.asarray(x, dtype=float) for x in xs)
        w = _strengths([b(x) for b, x in zip(self.banks, xs, strict=True)], self.idx)
        z = self.coeffs[:, -1].reshape((-1,) + (1,) * xs[0].ndim) + sum(
            self.coeffs[:, i].reshape((-1,) + (1,) * x.ndim) * x for i, x in enumerate(xs))
        den = w.sum(axis=0)
        return np.where(den > 0, (w * z).sum(axis=0) / np.where(den > 0, den, 1.0), np.nan)


def blur(mf: MF, fou: float) -> tuple[MF, MF]:
    """Upper and lower membership functions of an interval set around ``mf``."""
    a, b, c, d = mf.trapezoid()
    finite = [p for p in (a, b, c, d) if np.isfinite(p)]
    width = max(finite) - min(finite)  # a shoulder's span is its finite breakpoints'
    s = fou * width / 2
    up = MF("trap", (a - s, b, c, d + s))
    lo = MF("trap", (a + s, b, c, d - s)) if (b - a) > 2 * s and (d - c) > 2 * s else \
        MF("trap", (a + s, max(a + s, b), min(c, d - s), d - s))
    return up, lo


class _TrapBank(SetBank):
    def __init__(self, traps: Mapping[str, tuple[float, float, float, float]]) -> None:
        self.names = list(traps)
        t = np.array([traps[n] for n in self.names], dtype=float)
        self.a, self.b, self.c, self.d = (t[:, i] for i in range(4))
        with np.errstate(invalid="ignore"):
            self.rise = np.where(self.b > self.a, self.b - self.a, 1.0)
            self.fall = np.where(self.d > self.c, self.d - self.c, 1.0)
        self.has_rise = np.isfinite(self.a) & (self.b > self.a)
        self.has_fall = np.isfinite(self.d) & (self.d > self.c)


def km(c: np.ndarray, w_lo: np.ndarray, w_up: np.ndarray, max_iter: int = 50
       ) -> tuple[np.ndarray, np.ndarray]:
    """Karnik-Mendel type reduction.  ``c`` (R,) rule centres; ``w_lo``, ``w_up`` (R, N).
    Returns y_l, y_r (N,), iterating the switch point to its fixed point."""
    order = np.argsort(c)
    c = c[order]
    lo, up = w_lo[order], w_up[order]
    n = lo.shape[1]
    out = []
    for left in (True, False):
        w = (lo + up) / 2
        y = (c[:, None] * w).sum(0) / np.maximum(w.sum(0), 1e-300)
        for _ in range(max_iter):
            below = c[:, None] <= y[None, :]
            w = np.where(below, up, lo) if left else np.where(below, lo, up)
            y_new = (c[:, None] * w).sum(0) / np.maximum(w.sum(0), 1e-300)
            if np.allclose(y_new, y, rtol=0, atol=1e-12):
                y = y_new
                break
            y = y_new
        out.append(y.reshape(n))
    return out[0], out[1]


class IntervalType2:
    def __init__(self, name: str, inputs: Sequence[Mapping[str, MF]],
                 output_centres: Mapping[str, float], rules: Sequence[Rule],
                 fou: float = 0.2) -> None:
        self.name = name
        self.fou = fou
        ups, los = [], []
        for m in inputs:
            pairs = {k: blur(v, fou) for k, v in m.items()}
            ups.append(_TrapBank({k: p[0].trapezoid() for k, p in pairs.items()}))
            los.append(_TrapBank({k: p[1].trapezoid() for k, p in pairs.items()}))
        self.up_banks, self.lo_banks = ups, los
        self.out_names = list(output_centres)
        self.idx, self.out = _validate(rules, ups, self.out_names, name)
        self.centres = np.array([output_centres[n] for n in self.out_names])[self.out]

    def __call__(self, *xs: np.ndarray) -> np.ndarray:
        shape = np.broadcast(*xs).shape
        xs = tuple(np.broadcast_to(np.asarray(x, dtype=float), shape).ravel() for x in xs)
        w_up = _strengths([b(x) for b, x in zip(self.up_banks, xs, strict=True)], self.idx)
        w_lo = _strengths([b(x) for b, x in zip(self.lo_banks, xs, strict=True)], self.idx)
        w_lo = np.minimum(w_lo, w_up)
        yl, yr = km(self.centres, w_lo, w_up)
        return ((yl + yr) / 2).reshape(shape)

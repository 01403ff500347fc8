"""The numba loops behind ``protocols.fp`` for large arrays: one C library call an
element (numba lowers ``math.exp`` to libm's ``exp``; SVML is off, ``protocols.jit``)."""

from __future__ import annotations

import math

import numpy as np

from protocols.jit import njit


@njit(cache=True)
def exp(a: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = math.exp(a[i])


@njit(cache=True)
def sin(a: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = math.sin(a[i])


@njit(cache=True)
def cos(a: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = math.cos(a[i])


@njit(cache=True)
def arcsin(a: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = math.asin(a[i])


@njit(cache=True)
def log(a: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = math.log(a[i])


@njit(cache=True)
def tanh(a: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = math.tanh(a[i])


@njit(cache=True)
def arctan2(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = math.atan2(a[i], b[i])


@njit(cache=True)
def power(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = a[i] ** b[i]

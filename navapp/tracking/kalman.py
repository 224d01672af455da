"""Kalman filter over the needle's shape parameters (thesis section 3.2).

filterpy's two levels: pure functions :func:`predict` and :func:`update` on arrays,
and a small typed :class:`KalmanFilter` holding the state. The thesis' model is a
random walk (``x_t^- = x_{t-1}``, ``P_t^- = P_{t-1} + Q``) with the detection as a
direct measurement of (a subset of) the state; :func:`update` takes any linear ``H``.

Gating: :func:`mahalanobis_squared` of the innovation with respect to its
covariance ``S = H P H^T + R``; the tracker rejects a detection whose squared
distance exceeds the chi-square quantile for its dimension, so a single wrong
detection (a distractor, a gap) cannot drag the estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navapp.tracking.frozen import build_frozen
from navapp.tracking.smallmath import inverse_3x3

__all__ = [
    "CHI2_999",
    "GatedUpdate",
    "KalmanFilter",
    "mahalanobis_squared",
    "predict",
    "update",
]

#: 99.9 % quantiles of the chi-square distribution for 1..4 degrees of freedom.
CHI2_999 = {1: 10.828, 2: 13.816, 3: 16.266, 4: 18.467}


def predict(x: np.ndarray, P: np.ndarray, Q: np.ndarray, F: np.ndarray | None = None):
    """Time update: ``x^- = F x``, ``P^- = F P F^T + Q`` (F = identity by default).

    ``x`` (n,), ``P`` (n, n), ``Q`` (n, n). Returns new arrays ``(x^-, P^-)``.
    """
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    if F is None:
        return x.copy(), P + Q
    return F @ x, F @ P @ F.T + Q


def innovation(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray):
    """Innovation ``y = z - H x`` (m,) and its covariance ``S = H P H^T + R`` (m, m)."""
    y = np.asarray(z, dtype=np.float64) - H @ x
    S = H @ P @ H.T + R
    return y, S


def mahalanobis_squared(y: np.ndarray, S: np.ndarray) -> float:
    """``y^T S^-1 y`` for an innovation ``y`` (m,) with covariance ``S`` (m, m)."""
    return float(y @ np.linalg.solve(S, y))


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray | None = None):
    """Measurement update with ``z = H x + noise(R)``; H = identity by default.

    Uses the Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` so ``P`` stays
    symmetric positive semi-definite. Returns new arrays ``(x^+, P^+)``.
    """
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    if H is None:
        H = np.eye(len(x))
    y, S = innovation(x, P, z, R, H)
    K = np.linalg.solve(S.T, (P @ H.T).T).T  # P H^T S^-1
    x_new = x + K @ y
    ikh = np.eye(len(x)) - K @ H
    P_new = ikh @ P @ ikh.T + K @ R @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


@dataclass(frozen=True)
class GatedUpdate:
    """Outcome of :meth:`KalmanFilter.gated_update`: accepted, squared distance, gate."""

    accepted: bool
    distance2: float
    gate: float

    @classmethod
    def _of(cls, accepted: bool, distance2: float, gate: float) -> GatedUpdate:
        """``GatedUpdate(...)`` without ``__init__`` (:func:`build_frozen`; once or twice
        per frame)."""
        return build_frozen(cls, accepted=accepted, distance2=distance2, gate=gate)


class KalmanFilter:
    """A random-walk Kalman filter with Mahalanobis gating.

    ``x0`` (n,) initial state, ``P0`` (n, n) its covariance, ``Q`` (n, n) process
    noise per step. The state and covariance are exposed read-only (copies).
    """

    def __init__(self, x0, P0, Q) -> None:
        self._x = np.array(x0, dtype=np.float64)
        self._P = np.array(P0, dtype=np.float64)
        self._Q = np.array(Q, dtype=np.float64)
        n = len(self._x)
        if self._P.shape != (n, n) or self._Q.shape != (n, n):
            raise ValueError(f"P0 and Q must be {n}x{n}")
        self._eye = np.eye(n)  # copied per update (np.eye itself costs more)

    @property
    def x(self) -> np.ndarray:
        return self._x.copy()

    @property
    def P(self) -> np.ndarray:
        return self._P.copy()

    def state(self) -> list[float]:
        """The state ``x`` as Python floats (no array copy)."""
        return self._x.tolist()

    def predict(self, Q: np.ndarray | None = None) -> None:
        if Q is None:
            # the random walk of :func:`predict`: the state stays (it is never written
            # in place, so no copy is needed), the covariance grows by Q
            self._P = self._P + self._Q
            return
        self._x, self._P = predict(self._x, self._P, Q)

    def distance2(self, z, R, H) -> float:
        y, S = innovation(self._x, self._P, z, R, H)
        return mahalanobis_squared(y, S)

    def update(self, z, R, H=None) -> None:
        self._x, self._P = update(self._x, self._P, z, R, H)

    def gated_update(self, z, R, H, gate: float | None = None) -> GatedUpdate:
        """Update only when the squared Mahalanobis distance is within ``gate``.

        ``gate`` defaults to the 99.9 % chi-square quantile for the measurement's size.
        """
        H = np.atleast_2d(np.asarray(H, dtype=np.float64))
        z = np.atleast_1d(np.asarray(z, dtype=np.float64))
        R = np.atleast_2d(np.asarray(R, dtype=np.float64))
        g = CHI2_999.get(len(z), 20.0) if gate is None else float(gate)
        # one innovation for the gate and the update (same algebra as :func:`update`)
        x, P = self._x, self._P
        pht = P @ H.T
        S = H @ pht + R
        y = z - H @ x
        if S.shape == (1, 1):
            if not S[0, 0] > 0.0:
                return GatedUpdate._of(False, float("inf"), g)
            s_inv = 1.0 / S
        else:
            try:
                s_inv = np.linalg.inv(S)
            except np.linalg.LinAlgError:
                return GatedUpdate._of(False, float("inf"), g)
        d2 = float(y @ s_inv @ y)
        if not np.isfinite(d2) or d2 > g:
            return GatedUpdate._of(False, d2, g)
        K = pht @ s_inv
        ikh = np.eye(len(x)) - K @ H
        P_new = ikh @ P @ ikh.T + K @ R @ K.T
        self._x = x + K @ y
        self._P = 0.5 * (P_new + P_new.T)
        return GatedUpdate._of(True, d2, g)

    def gated_update_leading(self, z, R, gate: float) -> GatedUpdate:
        """:meth:`gated_update` of the leading ``m = len(z)`` state components (``H =
        [I_m 0]``): the same algebra with slices instead of products with ``H``.
        """
        z = np.asarray(z, dtype=np.float64)
        R = np.asarray(R, dtype=np.float64)
        m = len(z)
        x, P = self._x, self._P
        pht = P[:, :m]
        y = z - x[:m]
        if m == 2:
            # S = P[:2, :2] + R element by element in floats (the same four sums)
            (p00, p01), (p10, p11) = P[:2, :2].tolist()
            (r00, r01), (r10, r11) = R.tolist()
            a, b, c, d = p00 + r00, p01 + r01, p10 + r10, p11 + r11
            det = a * d - b * c
            if not (math.isfinite(det) and det > 0.0):
                return GatedUpdate._of(False, float("inf"), gate)
            # one flat tuple reshaped (numpy parses a nested list more slowly): the same
            # C-ordered (2, 2) array
            s_inv = np.array((d / det, -b / det, -c / det, a / det)).reshape(2, 2)
        else:
            S = P[:m, :m] + R
            try:
                s_inv = inverse_3x3(S) if m == 3 else np.linalg.inv(S)
            except np.linalg.LinAlgError:
                return GatedUpdate._of(False, float("inf"), gate)
        d2 = float(y @ s_inv @ y)
        if not math.isfinite(d2) or d2 > gate:
            return GatedUpdate._of(False, d2, gate)
        K = pht @ s_inv
        ikh = self._eye.copy() if len(self._eye) == len(x) else np.eye(len(x))
        ikh[:, :m] -= K
        P_new = ikh @ P @ ikh.T + K @ R @ K.T
        self._x = x + K @ y
        self._P = 0.5 * (P_new + P_new.T)
        return GatedUpdate._of(True, d2, gate)

    def gated_update_component(self, index: int, z: float, r: float, gate: float) -> GatedUpdate:
        """:meth:`gated_update` of one state component ``index`` measured as ``z`` with
        variance ``r`` (``H`` the unit row ``e_index``): the same Joseph-form algebra in
        scalars and outer products (no matrix products with ``H``).
        """
        x, P = self._x, self._P
        p_col = P[:, index]
        s = float(p_col[index]) + float(r)
        if not s > 0.0:
            return GatedUpdate._of(False, float("inf"), gate)
        y = float(z) - float(x[index])
        d2 = y * y / s
        if not math.isfinite(d2) or d2 > gate:
            return GatedUpdate._of(False, d2, gate)
        K = p_col / s
        # (I - K e^T) P (I - K e^T)^T + r K K^T
        k_col = K[:, None]
        A = P - k_col * P[index, :]
        P_new = A - A[:, index, None] * K + float(r) * (k_col * K)
        self._x = x + K * y
        self._P = 0.5 * (P_new + P_new.T)
        return GatedUpdate._of(True, d2, gate)

    def reset(self, x, P) -> None:
        """Replace state and covariance (re-initialisation, plane change)."""
        self._x = np.array(x, dtype=np.float64)
        self._P = np.array(P, dtype=np.float64)

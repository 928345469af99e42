"""Dubins paths: the shortest forward curves of bounded curvature between two poses.

Used by hybrid A* (``planner.frontend.hybrid_astar``) as its analytic expansion (Dolgov et
al., 2008): from an expanded node the search tries to close the gap to the goal with one
Dubins path, driven forward, or backward along the mirrored problem. These are cusp-free on
purpose: the stored chunks are resampled uniformly in base arc length (Appendix C), where a
cusp is a kink; Reeds-Shepp paths, the usual choice, are often shorter by adding cusps.

Each of the six words (LSL, RSR, LSR, RSL, RLR, LRL) is computed in closed form (Shkel and
Lumelsky, 2001) and kept only if integrating it lands on the goal: a candidate that does
not is dropped rather than trusted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi
_LAND_TOL = 1e-6


def _mod2pi(a: float) -> float:
    return a - TWO_PI * math.floor(a / TWO_PI)


@dataclass(frozen=True)
class DubinsPath:
    start: tuple[float, float, float]
    word: str  # e.g. "LSR"
    lengths: tuple[float, float, float]  # per segment, metres
    radius: float
    reverse: bool = False  # driven backward (the mirrored problem's solution)

    @property
    def length(self) -> float:
        return float(sum(self.lengths))

    def sample(self, step: float) -> np.ndarray:
        """Poses ``[n, 3]`` (x, y, theta, theta continuous) every ``step`` m, both ends included."""
        n = max(int(math.ceil(self.length / step)), 1)
        s = np.linspace(0.0, self.length, n + 1)
        x0, y0, th0 = self.start
        if self.reverse:
            th0 += math.pi
        out = np.empty((len(s), 3))
        bounds = np.concatenate([[0.0], np.cumsum(self.lengths)])
        x, y, th = x0, y0, th0
        for k, (seg, L) in enumerate(zip(self.word, self.lengths)):
            m = (s >= bounds[k]) & (s <= bounds[k + 1] + 1e-12)
            u = s[m] - bounds[k]
            out[m] = _integrate(x, y, th, seg, u, self.radius)
            x, y, th = _integrate(x, y, th, seg, np.array([L]), self.radius)[0]
        if self.reverse:
            out[:, 2] -= math.pi
        return out

    def end(self) -> np.ndarray:
        x0, y0, th0 = self.start
        x, y, th = x0, y0, th0 + (math.pi if self.reverse else 0.0)
        for seg, L in zip(self.word, self.lengths):
            x, y, th = _step(x, y, th, seg, L, self.radius)
        return np.array([x, y, th - (math.pi if self.reverse else 0.0)])


def _step(x: float, y: float, th: float, seg: str, u: float, r: float) -> tuple[float, float, float]:
    """Scalar ``_integrate`` (one pose; the landing check runs it for every candidate)."""
    if seg == "S":
        return x + u * math.cos(th), y + u * math.sin(th), th
    sgn = 1.0 if seg == "L" else -1.0
    a = th + sgn * u / r
    return x + sgn * r * (math.sin(a) - math.sin(th)), y - sgn * r * (math.cos(a) - math.cos(th)), a


def _integrate(x: float, y: float, th: float, seg: str, u: np.ndarray, r: float) -> np.ndarray:
    """Poses after driving ``u`` metres of segment ``seg`` (L, S, R) from (x, y, th)."""
    if seg == "S":
        return np.column_stack([x + u * math.cos(th), y + u * math.sin(th), np.full_like(u, th)])
    sgn = 1.0 if seg == "L" else -1.0
    a = th + sgn * u / r
    return np.column_stack([x + sgn * r * (np.sin(a) - math.sin(th)), y - sgn * r * (np.cos(a) - math.cos(th)), a])


def _words(alpha: float, beta: float, d: float) -> list[tuple[str, tuple[float, float, float]]]:
    """(word, normalized segment lengths) for every word that exists (Shkel & Lumelsky)."""
    sa, sb, ca, cb = math.sin(alpha), math.sin(beta), math.cos(alpha), math.cos(beta)
    cab = math.cos(alpha - beta)
    out = []
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)  # LSL
    if p2 >= 0:
        tmp = math.atan2(cb - ca, d + sa - sb)
        out.append(("LSL", (_mod2pi(-alpha + tmp), math.sqrt(p2), _mod2pi(beta - tmp))))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)  # RSR
    if p2 >= 0:
        tmp = math.atan2(ca - cb, d - sa + sb)
        out.append(("RSR", (_mod2pi(alpha - tmp), math.sqrt(p2), _mod2pi(-beta + tmp))))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)  # LSR
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out.append(("LSR", (_mod2pi(-alpha + tmp), p, _mod2pi(-_mod2pi(beta) + tmp))))
    p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)  # RSL
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out.append(("RSL", (_mod2pi(alpha - tmp), p, _mod2pi(beta - tmp))))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8  # RLR
    if abs(tmp) <= 1:
        p = _mod2pi(TWO_PI - math.acos(tmp))
        t = _mod2pi(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2)
        out.append(("RLR", (t, p, _mod2pi(alpha - beta - t + p))))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8  # LRL
    if abs(tmp) <= 1:
        p = _mod2pi(TWO_PI - math.acos(tmp))
        t = _mod2pi(-alpha - math.atan2(ca - cb, d + sa - sb) + p / 2)
        out.append(("LRL", (t, p, _mod2pi(_mod2pi(beta) - alpha - t + p))))
    return out


def dubins_paths(start, goal, radius: float, reverse: bool = False, max_length: float = math.inf) -> list[DubinsPath]:
    """Every Dubins path from ``start`` to ``goal`` (x, y, theta) no longer than
    ``max_length``, shortest first; with ``reverse`` the paths are driven backward."""
    x0, y0, t0 = (float(v) for v in start)
    x1, y1, t1 = (float(v) for v in goal)
    if reverse:
        t0, t1 = t0 + math.pi, t1 + math.pi
    dx, dy = x1 - x0, y1 - y0
    d = math.hypot(dx, dy) / radius
    phi = math.atan2(dy, dx) if d > 1e-12 else 0.0
    alpha, beta = _mod2pi(t0 - phi), _mod2pi(t1 - phi)
    out = []
    for word, lens in _words(alpha, beta, d):
        if sum(lens) * radius > max_length:
            continue
        path = DubinsPath((x0, y0, float(start[2])), word, tuple(float(v) * radius for v in lens), float(radius), reverse)
        e = path.end()
        dth = (e[2] - float(goal[2]) + math.pi) % TWO_PI - math.pi
        if math.hypot(e[0] - x1, e[1] - y1) < _LAND_TOL * max(1.0, radius) and abs(dth) < _LAND_TOL:
            out.append(path)
    return sorted(out, key=lambda p: p.length)

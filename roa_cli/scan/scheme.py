"""Sweeps of the parameter plane of primary families (sec:primary, fig:p1_p2_plane, fig:ROA_pixel).

A scheme hands out rounds of requests (family, p) and learns each outcome (non-convergent or
not). All rays of all families advance together, so one round is one batch for the engine.
Schemes are data in ``SCHEMES``:

- ``star``: rays equidistant in angle in the (p1, p2) plane (+1 and -1 for one parameter;
  quasi-random directions on the sphere for more). Along each ray the modulus grows by
  ``step`` from ``radius[0]`` until the first non-convergent function, then the bracket
  [last convergent, first non-convergent] is bisected to ``tolerance``.
- ``grid``: every point of a parameter grid, in batches.
- ``random``: points uniform in the ball of radius ``radius[1]`` (basin stability in the sense
  of Leng et al., introduction item (ii)).

With ``odd`` (f(-x) = -f(x), so phi and -phi are equivalent) the star scheme uses only the
half of the directions with angle in [0, pi).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np


@dataclass(frozen=True)
class Request:
    """One initial function to simulate: family index, its parameter vector, where it came from."""

    family: int
    p: tuple[float, ...]
    ray: int = -1          # ray number within the family (-1: not on a ray)
    modulus: float = float("nan")


def directions(m: int, rays: int, odd: bool = False, seed: int = 0) -> np.ndarray:
    """Unit directions (rays, m) in a family's parameter space."""
    if m == 1:
        return np.array([[1.0]]) if odd else np.array([[1.0], [-1.0]])
    if m == 2:
        span = np.pi if odd else 2 * np.pi
        ang = span * np.arange(rays) / rays
        return np.stack([np.cos(ang), np.sin(ang)], axis=1)
    from scipy.stats import norm, qmc

    u = qmc.Halton(d=m, scramble=True, seed=seed).random(rays)
    v = norm.ppf(np.clip(u, 1e-12, 1 - 1e-12))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if odd:
        v *= np.where(v[:, :1] < 0, -1.0, 1.0)
    return v


@dataclass
class Ray:
    family: int
    index: int
    direction: np.ndarray
    lo: float                  # largest modulus known convergent (bracket's low end)
    hi: float = float("nan")   # smallest modulus known non-convergent
    k: int = 1                  # next modulus of the march: radius[0] + k * step
    top: float = float("inf")   # largest modulus to march to
    done: bool = False
    #: the last admissible modulus before the ray leaves system.domain (NaN: it does not
    #: within top), and whether it is still to be probed
    exit: float = float("nan")
    probe: bool = False

    @property
    def bracketed(self) -> bool:
        return np.isfinite(self.hi)


class StarScheme:
    """The star-like scheme of sec:primary with modulus marching and bisection."""

    name = "star"

    def __init__(self, param_counts: list[int], rays: int, radius: tuple[float, float],
                 step: float, tolerance: float, *, odd: bool = False, lookahead: int = 1,
                 seed: int = 0, ray_directions: list[np.ndarray] | None = None,
                 ray_tops: list[np.ndarray] | None = None):
        self.radius = radius
        self.step = step
        self.tolerance = tolerance
        self.lookahead = max(1, int(lookahead))
        self.rays: list[Ray] = []
        for k, m in enumerate(param_counts):
            dirs = (ray_directions[k] if ray_directions is not None
                    else directions(m, rays, odd, seed))
            for i, d in enumerate(dirs):
                ray = Ray(k, i, np.asarray(d, dtype=float), lo=radius[0])
                ray.top = radius[1] if ray_tops is None else min(radius[1], ray_tops[k][i])
                self.rays.append(ray)
        self._pending: dict[int, list[tuple[float, int]]] = {}

    def next_round(self) -> list[Request]:
        out: list[Request] = []
        self._pending = {}
        for rid, ray in enumerate(self.rays):
            if ray.done:
                continue
            if not ray.bracketed and ray.probe:
                mods = [ray.exit]
                ray.probe = False
            elif not ray.bracketed:
                mods = [self.radius[0] + (ray.k + j) * self.step for j in range(self.lookahead)]
                mods = [m for m in mods if m <= ray.top + 1e-12]
                if not mods:
                    ray.done = True
                    continue
            else:
                # (a bracket as narrow as the doubles allow ends too, whatever the tolerance)
                if ray.hi - ray.lo <= max(self.tolerance, 4 * np.spacing(abs(ray.hi))):
                    ray.done = True
                    continue
                k = self.lookahead
                mods = list(ray.lo + (ray.hi - ray.lo) * np.arange(1, k + 1) / (k + 1))
            self._pending[rid] = []
            for m in mods:
                self._pending[rid].append((m, len(out)))
                out.append(Request(ray.family, tuple(float(v) for v in m * ray.direction),
                                   ray.index, float(m)))
        return out

    def update(self, requests: list[Request], nonconvergent: np.ndarray,
               exits: np.ndarray | None = None) -> None:
        """Learn a round's outcomes. ``exits``: per request, NaN inside system.domain, else
        the last admissible modulus before the ray leaves the domain (the ray then ends there,
        after probing that modulus; an outside bisection point ends the ray as it stands)."""
        for rid, items in self._pending.items():
            ray = self.rays[rid]
            first_nc = None
            last_c = ray.lo
            exit_at = None
            for m, pos in items:          # ascending moduli
                if exits is not None and np.isfinite(exits[pos]):
                    exit_at = float(exits[pos])
                    break
                if nonconvergent[pos]:
                    first_nc = m
                    break
                last_c = m
            if exit_at is not None:
                ray.lo = last_c
                ray.exit = exit_at
                if ray.bracketed:
                    ray.done = True
                else:
                    ray.top = min(ray.top, exit_at)
                    ray.k += len(items)     # the march is over: its next moduli are outside
                    ray.probe = exit_at > last_c
                    ray.done = not ray.probe
            elif first_nc is not None:
                ray.lo, ray.hi = last_c, first_nc
                if ray.hi - ray.lo <= self.tolerance:
                    ray.done = True
            else:
                ray.lo = last_c
                if ray.bracketed:
                    pass   # all bisection points convergent: bracket shrinks from below
                else:
                    ray.k += len(items)
        self._pending = {}

    def boundaries(self) -> list[dict]:
        """Per ray: family, ray index, direction, last convergent and first non-convergent
        modulus (NaN if the ray stayed convergent up to radius[1] or to the domain's boundary)
        and the last admissible modulus where the ray leaves system.domain (NaN: it does not)."""
        return [dict(family=r.family, ray=r.index, direction=r.direction, lo=r.lo, hi=r.hi,
                     exit=r.exit) for r in self.rays]


class FixedPointsScheme:
    """A fixed list of points in batches: the grid and random schemes."""

    def __init__(self, points: list[tuple[int, np.ndarray]], batch: int):
        self.points = points
        self.batch = max(1, int(batch))
        self.pos = 0

    def next_round(self) -> list[Request]:
        chunk = self.points[self.pos:self.pos + self.batch]
        self.pos += len(chunk)
        return [Request(k, tuple(float(v) for v in p)) for k, p in chunk]

    def update(self, requests, nonconvergent, exits=None) -> None:
        pass

    def boundaries(self) -> list[dict]:
        return []


def grid_points(grid: dict[str, tuple[float, float, int]], params: tuple[str, ...]) -> np.ndarray:
    """All points of a parameter grid (P, m); parameters not in the grid are 0."""
    axes = []
    for name in params:
        if name in grid:
            lo, hi, num = grid[name]
            axes.append(np.linspace(lo, hi, int(num)))
        else:
            axes.append(np.zeros(1))
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def ball_points(m: int, count: int, radius: float, seed: int) -> np.ndarray:
    """``count`` points uniform in the m-ball of the given radius (deterministic in seed)."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((count, m))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * radius * rng.random(count)[:, None] ** (1.0 / m)


def refinement_rays(dirs: np.ndarray, best: Iterable[int], levels: int = 2,
                    odd: bool = False) -> np.ndarray:
    """Directions between the best rays and their neighbours (2-parameter families): angles
    theta_best +- dtheta / 2^j, j = 1..levels, where dtheta is the rays' spacing (2 pi / R, or
    pi / R with ``odd``); directions already present (a ray, or the refinement of a
    neighbouring best ray) are not repeated."""
    if dirs.shape[1] != 2 or len(dirs) == 0:
        return np.zeros((0, dirs.shape[1]))
    ang = np.arctan2(dirs[:, 1], dirs[:, 0])
    d = (np.pi if odd else 2 * np.pi) / len(dirs)
    seen = list(ang)
    new = []
    for i in best:
        for j in range(1, levels + 1):
            for sgn in (-1, 1):
                a = ang[i] + sgn * d / 2 ** j
                gap = np.abs(np.angle(np.exp(1j * (np.array(seen) - a))))
                if gap.min() < 1e-9:
                    continue
                seen.append(a)
                new.append([np.cos(a), np.sin(a)])
    return np.array(new) if new else np.zeros((0, 2))

"""Seeded minimum-jerk point-to-point reaching trajectories in joint space.

A trajectory is a chain of segments between random targets; along each segment every joint
follows the minimum-jerk profile ``s(u) = 10u³ − 15u⁴ + 6u⁵`` (u = elapsed / duration), so
position, velocity and acceleration are continuous and the arm is at rest at each target.
The trajectory is analytic: :meth:`ReachingTrajectory.sample` evaluates q, q̇, q̈ at any times,
so the 1 kHz servo reference and the 100 Hz feedforward come from the same curve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nirc.errors import NircError


@dataclass(frozen=True)
class ReachingTrajectory:
    """Targets ``waypoints[s]`` reached at times ``times[s]`` (s = 0..S), min-jerk in between.

    ``times[0] == 0``; the arm rests at ``waypoints[0]`` before and at ``waypoints[-1]`` after.
    """

    waypoints: np.ndarray  # [S+1, dof]
    times: np.ndarray  # [S+1], strictly increasing

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def dof(self) -> int:
        return int(self.waypoints.shape[1])

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired (q, q̇, q̈) at times ``t`` (s): arrays [len(t), dof] (or [dof] for a scalar)."""
        scalar = np.ndim(t) == 0
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        seg = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        t0, t1 = self.times[seg], self.times[seg + 1]
        dur = t1 - t0
        u = np.clip((t - t0) / dur, 0.0, 1.0)[:, None]
        d = self.waypoints[seg + 1] - self.waypoints[seg]
        s = u**3 * (10 - 15 * u + 6 * u**2)
        ds = 30 * u**2 * (1 - u) ** 2  # ds/du
        dds = 60 * u * (1 - u) * (1 - 2 * u)  # d²s/du²
        # outside [0, duration] the arm rests at the end target: zero velocity and acceleration
        moving = ((t >= self.times[0]) & (t <= self.times[-1]))[:, None]
        q = self.waypoints[seg] + d * s
        qd = np.where(moving, d * ds / dur[:, None], 0.0)
        qdd = np.where(moving, d * dds / dur[:, None] ** 2, 0.0)
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd


# Peak speed of a min-jerk segment is 1.875·|Δq|/T, peak acceleration 5.7735·|Δq|/T².
MINJERK_PEAK_SPEED = 1.875
MINJERK_PEAK_ACCEL = 10.0 / np.sqrt(3.0)


def reaching_trajectory(
    lower: np.ndarray,
    upper: np.ndarray,
    duration: float,
    seed: int | np.random.Generator = 0,
    *,
    segment_s: tuple[float, float] = (1.0, 2.5),
    vmax: np.ndarray | float | None = None,
    accept: Callable[[np.ndarray], bool] | None = None,
    check_points: int = 9,
    start: np.ndarray | None = None,
    max_tries: int = 10_000,
) -> ReachingTrajectory:
    """Random reaching between targets drawn uniformly in the box [lower, upper] (rad).

    The caller passes a box already shrunk by the safety margin it wants (see
    :func:`plant_reaching`). Each segment lasts a duration drawn uniformly in ``segment_s``,
    lengthened where needed so that no joint's peak speed exceeds ``vmax``. ``accept(points)``
    may reject a segment (e.g. one along which the motors cannot hold the arm against gravity):
    it receives ``check_points`` poses evenly spaced along the segment, endpoints included, as a
    [check_points, dof] array (the path is a straight line in joint space, so this covers it), and
    a single pose [1, dof] for the start; a rejected target is redrawn, up to ``max_tries`` times.
    The trajectory covers at least ``duration`` seconds and starts at ``start`` (default: the
    first random target). Same seed → same trajectory.
    """
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    if lower.shape != upper.shape or lower.ndim != 1 or np.any(upper <= lower):
        raise NircError(f"reaching box is empty or malformed: lower {lower}, upper {upper}")
    if not (segment_s[0] > 0 and segment_s[1] >= segment_s[0]):
        raise NircError(f"segment duration range {segment_s} is invalid (need 0 < min <= max)")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    vmax_a = None if vmax is None else np.broadcast_to(np.asarray(vmax, dtype=np.float64), lower.shape)

    frac = np.linspace(0.0, 1.0, max(int(check_points), 2))[:, None]

    def draw(prev: np.ndarray | None) -> np.ndarray:
        for _ in range(max_tries):
            q = rng.uniform(lower, upper)
            pts = q[None, :] if prev is None else prev + frac * (q - prev)
            if accept is None or accept(pts):
                return q
        raise NircError(
            f"no acceptable reaching target found in {max_tries} draws; the reaching box is too tight"
        )

    cur = draw(None) if start is None else np.asarray(start, dtype=np.float64)
    points, times = [cur], [0.0]
    while times[-1] < duration:
        nxt = draw(cur)
        seg = rng.uniform(*segment_s)
        if vmax_a is not None:
            seg = max(seg, float(np.max(MINJERK_PEAK_SPEED * np.abs(nxt - cur) / vmax_a)))
        points.append(nxt)
        times.append(times[-1] + seg)
        cur = nxt
    return ReachingTrajectory(waypoints=np.array(points), times=np.array(times))


def reach_box(plant) -> tuple[np.ndarray, np.ndarray]:
    """The plant's target box: joint limits shrunk by its margin, capped to ``center ± half_width``."""
    spec = plant.spec
    lo, hi = plant.q_lower, plant.q_upper
    m = spec.reach_margin * (hi - lo)
    lo2, hi2 = lo + m, hi - m
    if spec.reach_half_width is not None:
        c, w = 0.5 * (lo + hi), np.asarray(spec.reach_half_width)
        lo2, hi2 = np.maximum(lo2, c - w), np.minimum(hi2, c + w)
    return lo2, hi2


def plant_reaching(plant, duration: float, seed: int | np.random.Generator = 0) -> ReachingTrajectory:
    """Reaching for a :class:`runtime.plant.Plant` with its documented box, speeds and gravity check.

    A segment is accepted when the nominal static gravity torque along it stays within
    ``reach_gravity_fraction`` of every effort limit, which leaves headroom for acceleration and
    for the unmodeled terms (without it Baxter's shoulder saturates on outstretched poses).
    """
    spec = plant.spec
    lo, hi = reach_box(plant)
    frac = spec.reach_gravity_fraction
    lim = plant.effort_limit

    def accept(points: np.ndarray) -> bool:
        return bool(np.all(np.abs(plant.gravity(points)) <= frac * lim))

    return reaching_trajectory(
        lo,
        hi,
        duration,
        seed,
        segment_s=spec.reach_segment_s,
        vmax=np.asarray(spec.reach_vmax),
        accept=accept,
    )


__all__ = [
    "MINJERK_PEAK_ACCEL",
    "MINJERK_PEAK_SPEED",
    "ReachingTrajectory",
    "plant_reaching",
    "reach_box",
    "reaching_trajectory",
]

"""Shared by both estimators: the chi-square gate on semantic fixes, re-localization when
rejected fixes keep agreeing with each other, initialisation from consistent fixes, and the
covariances fixes are gated and fused with."""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass
from functools import lru_cache
from itertools import pairwise

import gtsam
import numpy as np
from scipy.stats import chi2

from fusion.estimator.config import FusionConfig, GateConfig, InitConfig
from semantic.frontend.measurement import FrameInput, PoseFix
from semantic.geometry import invert, rotation_angle

_MAX_CORRELATION_INFLATION = 1e3  # two fixes at one time: the second adds next to nothing
_IMU_GAP_S = 0.1  # gyroscope samples further apart than this do not measure the motion between


def pose_residual(T_pred: np.ndarray, T_meas: np.ndarray) -> np.ndarray:
    """(6,) Log(T_pred^-1 T_meas) in [rotation, translation]: the right-perturbation error."""
    return gtsam.Pose3.Logmap(gtsam.Pose3(T_pred).between(gtsam.Pose3(T_meas)))


@dataclass(frozen=True)
class GateDecision:
    accepted: bool
    d2: float  # squared Mahalanobis distance of the fix to the prediction
    relocalize: bool  # the rejected fixes agree: the estimate, not they, is wrong


@lru_cache(maxsize=16)
def held_threshold(chi2_six: float, held: int) -> float:
    """The gate's squared-distance threshold for a fix that holds ``held`` directions, at the
    tail probability ``chi2_six`` has at six: a partial fix's free directions add next to
    nothing to its distance, so tested against the six-direction threshold it would pass
    errors of 9 sigma in the three it holds (the construction site's first map fix)."""
    if held >= 6:
        return chi2_six
    return float(chi2.isf(chi2.sf(chi2_six, 6), max(held, 1)))


class FixGate:
    """Accepts fixes within ``chi2`` of the prediction (at the same tail probability for the
    directions a partial fix holds, :func:`held_threshold`); remembers the rejected ones.

    A kidnap or a wrong initialisation shows as rejected fixes that all need the same
    correction ``D = T_fix T_pred^-1``; false fixes need different ones. When
    ``relocalize_fixes`` rejected fixes since the last accepted one agree on D over
    ``relocalize_min_span``, the gate says re-localize instead of rejecting forever. The
    span keeps a mismatch repeated over a few frames from moving a well-supported estimate;
    an estimate that a false fix moved (accepted where the prediction was wide, after a gap)
    stands on that fix and the few accepted since, so the full rejected fixes of the window
    that agree re-localize as soon as they outnumber those.
    """

    def __init__(self, cfg: GateConfig) -> None:
        self.cfg = cfg
        self._rejected: deque[tuple[float, np.ndarray]] = deque()  # since the last accepted
        self._window_rejected: deque[tuple[float, np.ndarray]] = deque()
        self._supporting: deque[float] = deque()  # accepted since the estimate last jumped

    def test(
        self, fix: PoseFix, T_pred: np.ndarray, cov_pred: np.ndarray, fix_cov: np.ndarray
    ) -> GateDecision:
        """``cov_pred`` and ``fix_cov`` are 6x6 [rotation, translation] (fix_cov scaled)."""
        r = pose_residual(T_pred, fix.T_world_camera)
        S = cov_pred + fix_cov
        d2 = float(r @ np.linalg.solve(S, r))
        t = fix.timestamp
        self._forget(t - self.cfg.relocalize_window)
        D = fix.T_world_camera @ invert(T_pred)
        if d2 <= held_threshold(self.cfg.chi2, 6 - fix.free_directions):
            self._rejected.clear()
            if not self._same_correction(D, np.eye(4)):  # the estimate jumped to this fix
                self._supporting.clear()
            self._supporting.append(t)
            return GateDecision(True, d2, False)
        self._rejected.append((t, D))
        if not fix.free_directions:  # a partial fix's free directions are the prediction's
            self._window_rejected.append((t, D))
        relocalize = self._agree(self._rejected, by_span=True) or self._agree(
            self._window_rejected, by_span=False
        )
        if relocalize:
            self.reset()
        return GateDecision(False, d2, relocalize)

    def _forget(self, before: float) -> None:
        """Drop what is older than the window."""
        for queue in (self._rejected, self._window_rejected):
            while queue and queue[0][0] < before:
                queue.popleft()
        while self._supporting and self._supporting[0] < before:
            self._supporting.popleft()

    def _agree(self, rejected: deque[tuple[float, np.ndarray]], by_span: bool) -> bool:
        """Enough of the ``rejected`` fixes need the latest one's correction: over a long
        enough span (``by_span``), else more of them than the fixes the estimate stands on."""
        if len(rejected) < self.cfg.relocalize_fixes:
            return False
        ref = rejected[-1][1]
        times = [t for t, D in rejected if self._same_correction(D, ref)]
        if len(times) < self.cfg.relocalize_fixes:
            return False
        if by_span:
            return times[-1] - times[0] >= self.cfg.relocalize_min_span
        return len(times) > len(self._supporting)

    def _same_correction(self, D: np.ndarray, ref: np.ndarray) -> bool:
        if np.linalg.norm(D[:3, 3] - ref[:3, 3]) > self.cfg.consistency_position:
            return False
        angle = np.rad2deg(rotation_angle(D[:3, :3].T @ ref[:3, :3]))
        return angle <= self.cfg.consistency_angle

    def reset(self, started: float | None = None) -> None:
        """Forget every fix; ``started``: the estimate (re)starts at this time from a fix
        (or a known pose), which supports it."""
        self._rejected.clear()
        self._window_rejected.clear()
        self._supporting.clear()
        if started is not None:
            self._supporting.append(started)


class FixInitializer:
    """Waits for ``fixes`` mutually consistent fixes (motion-bounded; the config's unless
    given) before trusting one.

    At start-up (:meth:`offer`) it waits ``patience`` seconds after the first fix for precise
    ones (position std at most ``precise_sigma``): objects alone put a pose decimetres off,
    and that error would stay in the estimate until a precise fix comes. When none has come
    by then, the last consistent coarse set serves, and the frames since its fix are handed
    back to catch up on. A precise fix that no other confirms starts alone after
    ``confirm_wait`` only if no fix in that time contradicted it; the newest precise fix
    then waits in its place.
    """

    def __init__(self, cfg: InitConfig, fixes: int | None = None) -> None:
        self.cfg = cfg
        self.fixes = cfg.fixes if fixes is None else fixes
        self._fixes: deque[PoseFix] = deque()
        # Per fix: the odometry chain's pose at it (T_origin_camera) and which unbroken chain
        # that is, when frames come through offer() with odometry; else None.
        self._moved: deque[tuple[int, np.ndarray] | None] = deque()
        self._chain: tuple[int, np.ndarray] | None = None  # at the latest frame offered
        self._chains = 0
        self._frames: deque[FrameInput] = deque()  # since the window's oldest fix
        self._first: float | None = None
        self._held: PoseFix | None = None  # consistent but coarse, waiting for patience
        self._single: PoseFix | None = None  # precise but alone, waiting for a second opinion

    def add(self, fix: PoseFix, moved: tuple[int, np.ndarray] | None = None) -> PoseFix | None:
        """The fix to initialise from, once ``fixes`` in the window agree with it (it among
        them); else None. Any of the window's fixes count, not only the last ones: false
        fixes between correct ones (each off its own way) must not keep these apart.
        ``moved``: the odometry chain at the fix (see :meth:`_agree`)."""
        self._fixes.append(fix)
        self._moved.append(moved)
        while self._fixes and fix.timestamp - self._fixes[0].timestamp > self.cfg.window:
            self._fixes.popleft()
            self._moved.popleft()
        if len(self._fixes) < self.fixes:
            return None
        return fix if 1 + self._agreeing() >= self.fixes else None

    def _agreeing(self) -> int:
        """How many of the window's other fixes agree with the newest."""
        fix, moved = self._fixes[-1], self._moved[-1]
        others = zip(list(self._fixes)[:-1], list(self._moved)[:-1], strict=True)
        return sum(self._agree(a, fix, a_moved, moved) for a, a_moved in others)

    def _agree(
        self,
        a: PoseFix,
        b: PoseFix,
        a_moved: tuple[int, np.ndarray] | None = None,
        b_moved: tuple[int, np.ndarray] | None = None,
    ) -> bool:
        """``b`` is where ``a`` moved to: by the odometry between them when one unbroken
        chain of it links them (within the tolerance and both fixes' 3 sigma), else by the
        motion possible in the time between them. At 70 % false fixes, a metre or two off
        each, the speed bound alone let false ones a third of a second apart agree."""
        if a_moved is not None and b_moved is not None and a_moved[0] == b_moved[0]:
            return self._agree_by_odometry(a, b, invert(a_moved[1]) @ b_moved[1])
        dt = abs(b.timestamp - a.timestamp)
        moved = np.linalg.norm(b.T_world_camera[:3, 3] - a.T_world_camera[:3, 3])
        turned = np.rad2deg(rotation_angle(a.T_world_camera[:3, :3].T @ b.T_world_camera[:3, :3]))
        return bool(
            moved <= self.cfg.max_speed * dt + self.cfg.tolerance
            and turned <= self.cfg.max_rate_deg * dt + 5.0
        )

    def _agree_by_odometry(self, a: PoseFix, b: PoseFix, M_a_b: np.ndarray) -> bool:
        """The fixes' relative pose is the odometry's ``M_a_b`` (4, 4) T_a_b."""
        E = invert(invert(a.T_world_camera) @ b.T_world_camera) @ M_a_b
        sigma_pos = np.sqrt(_largest_variance(a, 3) + _largest_variance(b, 3))
        sigma_rot = np.rad2deg(np.sqrt(_largest_variance(a, 0) + _largest_variance(b, 0)))
        return bool(
            np.linalg.norm(E[:3, 3]) <= self.cfg.tolerance + 3.0 * sigma_pos
            and np.rad2deg(rotation_angle(E[:3, :3])) <= 5.0 + 3.0 * sigma_rot
        )

    def _confirmed(self) -> bool:
        """Another fix in the window agrees with the newest (a start needs no second opinion
        when ``fixes`` > 1 asked for more already, or none is waited for)."""
        if self.fixes > 1 or self.cfg.confirm_wait <= 0:
            return True
        return self._agreeing() > 0

    def offer(self, frame: FrameInput) -> list[FrameInput] | None:
        """Start-up: None while waiting; else the frames to start from, the first carrying
        the fix to initialise from, the others (if any) later ones to process as usual."""
        if frame.start and frame.fix is not None:
            self.reset()
            return [frame]
        self._frames.append(frame)
        while self._frames and frame.timestamp - self._frames[0].timestamp > self.cfg.window:
            self._frames.popleft()
        self._follow(frame)
        if frame.fix is not None:
            if self._first is None:
                self._first = frame.timestamp
            chosen = self.add(frame.fix, self._chain)
            single = self._single
            if single is not None and not self._agree(
                single, frame.fix, self._moved_at(single), self._chain
            ):
                # Contradicted: alone it was a guess; with a fix against it, a coin toss
                # (at 70 % false fixes, a false lone start held 13 frames a metre off).
                self._single = None
            if chosen is not None:
                if self._precise(chosen):
                    if self._confirmed():
                        self.reset()
                        return [frame]
                    if self._single is None:
                        self._single = chosen
                elif self._patient(frame.timestamp):
                    self.reset()
                    return [frame]
                else:
                    self._held = chosen
        single = self._single
        if single is not None and frame.timestamp - single.timestamp >= self.cfg.confirm_wait:
            return self._start_back(single)
        if self._held is not None and self._patient(frame.timestamp):
            return self._start_back(self._held)
        return None

    def _start_back(self, fix: PoseFix) -> list[FrameInput] | None:
        """The frames from ``fix``'s on, to start from it and catch up; None, and ``fix``
        no longer waited on, once its frame has left the window or a gap nothing measured
        the motion over parts it from now (see ``InitConfig.max_carry_gap``)."""
        frames = [f for f in self._frames if f.timestamp >= fix.timestamp]
        if frames and frames[0].fix is fix and self._carried(frames):
            self.reset()
            return frames
        self._single = None if self._single is fix else self._single
        self._held = None if self._held is fix else self._held
        kept = [(f, m) for f, m in zip(self._fixes, self._moved, strict=True) if f is not fix]
        self._fixes, self._moved = deque(f for f, _ in kept), deque(m for _, m in kept)
        return None

    def _carried(self, frames: list[FrameInput]) -> bool:
        """``frames`` spent at most ``max_carry_gap`` in all between frames that neither
        odometry nor a gyroscope links (:func:`_linked`)."""
        unmeasured = sum(
            b.timestamp - a.timestamp for a, b in pairwise(frames) if not _linked(a, b)
        )
        return unmeasured <= self.cfg.max_carry_gap

    def _patient(self, t: float) -> bool:
        """The wait for precise fixes is over."""
        return self._first is not None and t - self._first >= self.cfg.patience

    def _precise(self, fix: PoseFix) -> bool:
        return bool(np.sqrt(_largest_variance(fix, 3)) <= self.cfg.precise_sigma)

    def _follow(self, frame: FrameInput) -> None:
        """Carry the odometry chain on to ``frame``; a frame without accepted odometry from
        the one before starts a new chain."""
        last = self._frames[-2] if len(self._frames) > 1 else None
        if self._chain is None or last is None or not _by_odometry(last, frame):
            self._chains += 1
            self._chain = (self._chains, np.eye(4))
        else:
            self._chain = (self._chain[0], self._chain[1] @ frame.odometry.T_previous_current)

    def _moved_at(self, fix: PoseFix) -> tuple[int, np.ndarray] | None:
        """The odometry chain at ``fix``; None once it has left the window (a gap in the
        frames longer than it)."""
        return next((m for f, m in zip(self._fixes, self._moved, strict=True) if f is fix), None)

    def reset(self) -> None:
        self._fixes.clear()
        self._moved.clear()
        self._chain = None
        self._frames.clear()
        self._first = None
        self._held = None
        self._single = None


def _by_odometry(before: FrameInput, frame: FrameInput) -> bool:
    """``frame`` carries the odometry's motion from ``before`` (a FrameInput holds accepted
    steps only)."""
    step = frame.odometry
    return step is not None and abs(step.t_previous - before.timestamp) <= 1e-6


def _linked(before: FrameInput, frame: FrameInput) -> bool:
    """The motion from ``before`` to ``frame`` was measured: by odometry, or by gyroscope
    samples that leave no gap longer than a tenth of a second."""
    if _by_odometry(before, frame):
        return True
    imu = frame.imu
    if imu is None or not len(imu):
        return False
    edges = np.concatenate([[before.timestamp], imu.t, [frame.timestamp]])
    return bool(np.max(np.diff(edges)) <= _IMU_GAP_S)


def _largest_variance(fix: PoseFix, start: int) -> float:
    """The largest variance of the fix's rotation (``start`` 0, rad^2) or position (3, m^2)."""
    return float(np.linalg.eigvalsh(fix.covariance[start : start + 3, start : start + 3])[-1])


class LostRecovery:
    """Every fix rejected for longer than ``gate.relocalize_window`` since the last one
    accepted: a wrong start, or a divergence, that drifts too fast for the gate's rejected
    fixes to agree on one correction. ``init.lost_fixes`` mutually consistent fixes among
    them restart the estimate."""

    def __init__(self, cfg: FusionConfig) -> None:
        self.window = cfg.gate.relocalize_window
        self.unconfirmed_window = cfg.init.unconfirmed_window
        self._consistent = FixInitializer(cfg.init, cfg.init.lost_fixes)
        self._start: float | None = None  # when the estimate last started from a fix

    def started(self, t: float) -> None:
        """The estimate (re)started from a fix at ``t``: until a later fix is accepted, the
        start rests on that fix alone."""
        self._start = t
        self._consistent.reset()

    def restart_from(self, fix: PoseFix, t: float, last_accepted: float | None) -> PoseFix | None:
        """The fix to restart from, after this rejected one; None while not lost, or not yet
        consistent."""
        if last_accepted is None:
            return None
        unconfirmed = self._start is not None and last_accepted <= self._start
        if t - last_accepted <= (self.unconfirmed_window if unconfirmed else self.window):
            return None
        return self._consistent.add(fix)


def started_back(first: FrameInput, now: FrameInput) -> str:
    """The event of a start from the fix of an earlier frame, caught up to ``now``."""
    return f"initialised (from the fix {now.timestamp - first.timestamp:.2f} s back)"


def fix_covariance(fix: PoseFix, cfg: FusionConfig) -> np.ndarray:
    """(6, 6) camera-frame covariance a fix enters fusion with, the same in both estimators:
    the front-end's scaled by ``prior_scale`` (ICP's treats neighbouring pixels' errors as
    independent), plus floors for errors it does not model at all: the configured ones, or
    the map's own where its mapping run measured more (``PoseFix.map_floor``); a known
    start's (source "start") as configured, since no front-end made it."""
    if fix.source == "start":
        return fix.covariance
    floor = np.array([np.deg2rad(cfg.fix_floor_rot_deg)] * 3 + [cfg.fix_floor_pos] * 3)
    if fix.map_floor is not None:
        floor = np.maximum(floor, fix.map_floor)
    return cfg.prior_scale**2 * fix.covariance + np.diag(floor**2)


def correlation_inflation(dt: float | None, tau: float) -> float:
    """How much less than an independent one a measurement adds when another of the same
    thing came ``dt`` seconds before (None: none did) and their errors follow a first-order
    Gauss-Markov process of correlation time ``tau`` (s; 0: independent): its covariance is
    multiplied by (1 + rho) / (1 - rho), rho = exp(-dt / tau), the factor by which such
    samples fall short of independent ones in a long run."""
    if dt is None or tau <= 0.0:
        return 1.0
    rho = float(np.exp(-max(dt, 0.0) / tau))
    return min((1.0 + rho) / max(1.0 - rho, 1e-9), _MAX_CORRELATION_INFLATION)


def widening_since(last: dict, key: Hashable, t: float, tau: float) -> float:
    """:func:`correlation_inflation` of a measurement at ``t`` over the time since the last
    one of stream ``key`` (``last``: key -> time; absent: none before), which now becomes
    ``t``."""
    before = last.get(key)
    last[key] = t
    return correlation_inflation(None if before is None else t - before, tau)


class FixCorrelation:
    """When a fix of each kind was last fused: a map-tracking fix shares the error of the
    map's surfaces in view with the map fix before it, a semantic fix its objects' with the
    semantic fix before it; between the kinds the errors differ (the living room interleaves
    them: counted as one kind, a map fix right after a semantic one added next to nothing)."""

    def __init__(self) -> None:
        self._last: dict[bool, float] = {}  # is a map fix: when the last one was fused

    def covariance(self, fix: PoseFix, cfg: FusionConfig) -> np.ndarray:
        """(6, 6) covariance ``fix``'s information enters fusion with now, which records it
        as fused: :func:`fix_covariance` times :func:`correlation_inflation` over the time
        since the fix of its kind fused before it and ``fix_correlation_s``
        (``map_fix_correlation_s`` for map-tracking fixes).

        Consecutive fixes see the same surfaces from nearly the same pose, so their errors are
        alike (on TUM fr1/rpy the autocorrelation of fix errors is 0.88 a frame apart and 0.45
        at 0.3 s): fused as independent, thirty fixes a second would average down an error
        they share, and the estimate's covariance would shrink below its error. The gate,
        which asks whether one fix fits, keeps :func:`fix_covariance`."""
        is_map = fix.source == "map"
        tau = cfg.map_fix_correlation_s if is_map else cfg.fix_correlation_s
        return fix_covariance(fix, cfg) * widening_since(self._last, is_map, fix.timestamp, tau)

    def fused(self, fix: PoseFix) -> None:
        """Record ``fix`` as fused (an initialisation from it, say)."""
        self._last[fix.source == "map"] = fix.timestamp

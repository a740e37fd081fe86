"""Stop-and-go realism: the same traffic statistics on real trajectories (NGSIM I-80) and on SUMO.

``realism_stats(vehicle_id, t, x, lane, window)`` is the one function that computes them, from
trajectory samples (vehicle id, time s, position m along the road, lane label), on Edie cells of
``window.dx`` x ``window.dt`` (default 20 m x 5 s) over [x0, x1] x [t0, t1], all lanes pooled
(``calibration.edie.edie_fields``). Per-lane figures divide the pooled ones by the number of lanes.

Statistics (keys of the result; SI inside, the units are in the names):

- ``density_veh_km_lane``: mean Edie density over the window (total time spent / area / lanes).
- ``flow_veh_h_lane``: mean Edie flow (total distance travelled / area / lanes): the centre of the
  flow-density cloud together with the density.
- ``speed_kmh``: space-mean speed of the window, total distance / total time.
- ``speed_std_kmh``: per location (x cell), the standard deviation over time of the cell speed;
  median over the locations.
- ``slow_share``: share of the (non-empty) cells with an Edie speed below ``window.v_slow``
  (20 km/h).
- ``period_s``: the mean oscillation period of the speed series, their spectral mean period Tm01 =
  m0 / m1 (as in wave statistics: m_k = sum f^k S(f)). Per location the speed series is detrended
  (least-squares line removed) and Hann-windowed, the periodograms are averaged over the locations,
  and the moments are taken over the periods from 30 s (the cell-noise scale) to half the series
  length (``spectral_period``). ``period_median_s``: the same per location, median over locations.
  Tm01 rather than the lag of the first autocorrelation peak (``acf_period``, reported as
  ``period_acf_s``): on I-80 that peak is r = 0.06, inside the autocorrelation's sampling noise, and it
  moves between 92 and 284 s with the half of the record or the lanes used, where Tm01 stays within
  101-116 s (docs/sumo.md, "The period statistic").
- ``period_acf_s``: the autocorrelation period, for comparison: the autocorrelations of the detrended series averaged
  over the locations, smoothed by a 30 s running mean, and the lag of the first positive peak after
  the first zero crossing (a maximum within +-30 s, parabola-refined), searched up to half the
  series length.
- ``wave_speed_kmh``: signed propagation speed of the speed oscillations (negative: upstream).
  For every pair of locations (upstream i, downstream j) the cross-correlation of the detrended
  series gives the lag tau_ij by which i follows j (parabola-refined peak within +-``max_lag``);
  the wave speed c solves tau = -d / c in least squares over the pairs (d = x_j - x_i):
  c = -sum(d^2) / sum(d tau).
- ``fd_flow_cv``: spread of the flow-density cloud, the coefficient of variation of the cell flows
  (std / mean). Why this one: on a 60-80 m window in congestion the cloud is a blob, not a branch,
  so its slope is dominated by noise; the flow spread says how strongly the waves modulate the
  throughput, which the mean flow (centre) does not.

The cell speeds of empty cells are NaN; the series statistics interpolate them linearly in time
(per location) and report ``empty_share`` so that a mostly empty window is visible.

Microscopic statistics (``MICRO_KEYS``, from the samples' speeds v, on the same window; a sample is in
the window when x0 <= x < x1 and t0 <= t <= t1):

- ``decel_gt2_share``, ``decel_gt3_share``, ``decel_gt4_5_share``: share of vehicle-time decelerating
  harder than 2, 3 and 4.5 m/s^2. Per vehicle a = (v(t + 1 s) - v(t)) / 1 s for every sample t that has a
  sample of the same vehicle exactly 1 s later, both in the window (``accelerations``); every sample
  stands for the same time (one sampling period), so the share of these pairs is the share of time.
- ``acc_std_m_s2``: the standard deviation of the same accelerations.
- ``headway_median_s``, ``headway_p15_s``: median and 15th percentile of the congested time headways:
  per follower sample in the window with 1 m/s < v < 60 km/h, the spacing to its leader (the nearest
  sample ahead in the same lane at the same time, front to front) / v (``time_headways``); followers
  without a sample ahead are left out.
- ``lane_changes_per_veh_km``: lane label changes between consecutive samples of a vehicle, both in the
  window, per vehicle-km travelled in it (Edie's total distance).

Events (``EVENT_KEYS``, SUMO only: ``sumo_stats``): SUMO's emergency braking and collisions after the
warm-up, both counted by SUMO over the whole network (``SumoPlant.totals``), per 100 vehicle-km of the
whole network (``ttd_net``). For I-80 they are None: the record holds no such event counts.

``TARGETS`` are the bands the SUMO plant is held to (ratios SUMO / I-80, or SUMO's own value);
``check_targets`` gives the verdicts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from calibration.edie import edie_fields
from models.control import ConstantOutflow

from .runner import run_sumo, run_sumo_isolated

KMH = 3.6
STAT_KEYS = ("density_veh_km_lane", "flow_veh_h_lane", "speed_kmh", "speed_std_kmh", "slow_share", "period_s",
             "wave_speed_kmh", "fd_flow_cv")
DECEL_THRESHOLDS = (2.0, 3.0, 4.5)  # m/s^2, of the deceleration shares
MICRO_KEYS = ("decel_gt2_share", "decel_gt3_share", "decel_gt4_5_share", "acc_std_m_s2", "headway_median_s",
              "headway_p15_s", "lane_changes_per_veh_km")
EVENT_KEYS = ("emergency_braking_per_100_veh_km", "collisions_per_100_veh_km")
RATIO_KEYS = (*STAT_KEYS, *MICRO_KEYS)  # the statistics compared as SUMO / I-80
ACC_LAG = 1.0  # s: accelerations are speed differences over this lag
V_CONGESTED = 60.0 / KMH  # m/s: headway samples are those of followers slower than this ...
V_MOVING = 1.0  # m/s: ... and faster than this


@dataclass(frozen=True)
class RealismWindow:
    """Space-time window and aggregation of the realism statistics (SI: m, s, m/s).

    x0, x1: road positions (m); t0, t1: times (s); dx, dt: Edie cell size; v_slow: speed threshold of
    ``slow_share`` (m/s, default 20 km/h); max_lag: the largest cross-correlation lag searched (s);
    lanes: number of lanes for the per-lane figures (None: the distinct lane labels in the window).
    """

    x0: float
    x1: float
    t0: float
    t1: float
    dx: float = 20.0
    dt: float = 5.0
    v_slow: float = 20.0 / KMH
    max_lag: float = 60.0
    lanes: int | None = None

    def __post_init__(self) -> None:
        for name in ("x0", "x1", "t0", "t1", "dx", "dt", "v_slow", "max_lag"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"realism window {name} must be finite, got {v!r}")
        if not (self.dx > 0 and self.dt > 0 and self.v_slow > 0 and self.max_lag > 0):
            raise ValueError("realism window dx, dt, v_slow and max_lag must be positive")
        nx, nt = (self.x1 - self.x0) / self.dx, (self.t1 - self.t0) / self.dt
        if nx < 2 - 1e-9 or abs(nx - round(nx)) > 1e-6:
            raise ValueError(f"x window [{self.x0}, {self.x1}] m must hold at least 2 whole cells of {self.dx} m")
        if nt < 8 - 1e-9 or abs(nt - round(nt)) > 1e-6:
            raise ValueError(f"t window [{self.t0}, {self.t1}] s must hold at least 8 whole cells of {self.dt} s")
        if self.lanes is not None and (not isinstance(self.lanes, int) or self.lanes < 1):
            raise ValueError(f"lanes must be a positive integer or None, got {self.lanes!r}")

    def contains(self, x, t) -> np.ndarray:
        """The samples at positions x (m) and times t (s) inside the window: x in [x0, x1), t in [t0, t1]."""
        x, t = np.asarray(x), np.asarray(t)
        return (x >= self.x0) & (x < self.x1) & (t >= self.t0) & (t <= self.t1)

    @property
    def x_edges(self) -> np.ndarray:
        return np.linspace(self.x0, self.x1, int(round((self.x1 - self.x0) / self.dx)) + 1)

    @property
    def t_edges(self) -> np.ndarray:
        return np.linspace(self.t0, self.t1, int(round((self.t1 - self.t0) / self.dt)) + 1)

    def to_dict(self) -> dict:
        return asdict(self)


def _detrend(y: np.ndarray) -> np.ndarray:
    k = np.arange(y.size, dtype=float)
    a, b = np.polyfit(k, y, 1)
    return y - (a * k + b)


def _fill_time(v: np.ndarray) -> np.ndarray:
    """NaN entries of a time series replaced by linear interpolation (constant at the ends)."""
    ok = np.isfinite(v)
    if ok.all() or not ok.any():
        return v
    k = np.arange(v.size)
    return np.interp(k, k[ok], v[ok])


def _parabola(y: np.ndarray, i: int) -> float:
    """Sub-sample position of a peak at index i (parabola through i-1, i, i+1)."""
    if i <= 0 or i >= y.size - 1:
        return float(i)
    a, b, c = y[i - 1], y[i], y[i + 1]
    den = a - 2 * b + c
    return float(i) if den >= 0 else i + 0.5 * (a - c) / den


def _acf(y: np.ndarray, max_k: int) -> np.ndarray:
    y = y - y.mean()
    den = float(np.dot(y, y))
    if den <= 0:
        return np.full(max_k + 1, np.nan)
    n = y.size
    return np.array([np.dot(y[: n - k], y[k:]) / den for k in range(max_k + 1)])


def _first_peak(r: np.ndarray, half: int) -> float:
    """Index (parabola-refined) of the first positive local maximum of r after its first zero
    crossing, a maximum over +-half samples around it; NaN if there is none."""
    neg = np.nonzero(r <= 0)[0]
    if neg.size == 0:
        return math.nan
    for i in range(int(neg[0]) + 1, r.size - 1):
        lo, hi = max(i - half, 0), min(i + half + 1, r.size)
        if r[i] > 0 and r[i] >= r[lo:hi].max():
            return _parabola(r, i)
    return math.nan


def acf_period(series: list[np.ndarray], dt: float, smooth: float = 30.0) -> float:
    """Dominant oscillation period (s) of one or several series sampled every dt (s): each series
    detrended, their autocorrelations averaged, smoothed by a running mean over ``smooth`` s, and the
    period is the lag of the first positive peak after the first zero crossing (a maximum within
    +-smooth of it), searched up to half the series length; NaN if there is none."""
    rs = []
    for y in series:
        y = _detrend(np.asarray(y, float))
        r = _acf(y, y.size // 2)
        if np.isfinite(r).all():
            rs.append(r)
    if not rs:
        return math.nan
    r = np.mean(rs, axis=0)
    k = max(int(round(smooth / dt)), 1)
    if k > 1:
        r = np.convolve(np.pad(r, (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, mode="valid")
    return _first_peak(r, k) * dt


def spectral_period(series: list[np.ndarray], dt: float, shortest: float = 30.0) -> float:
    """Spectral mean period Tm01 = m0 / m1 (s) of one or several series sampled every dt (s): each series
    detrended and Hann-windowed, their periodograms S(f) averaged, m_k = sum f^k S(f) over the
    frequencies of the periods from ``shortest`` s to half the series length; NaN if the series are
    too short for that band or carry no variation in it."""
    ps = []
    n = None
    for y0 in series:
        y0 = np.asarray(y0, float)
        y = _detrend(y0)
        if n is not None and y.size != n:
            raise ValueError("spectral_period: the series must have the same length")
        n = y.size
        if np.abs(y).max() <= 1e-9 * max(1.0, float(np.abs(y0).max())):
            continue  # a straight line carries no oscillation (only rounding is left)
        ps.append(np.abs(np.fft.rfft(y * np.hanning(n))) ** 2)
    if not ps:
        return math.nan
    f = np.fft.rfftfreq(n, dt)
    band = (f >= 2.0 / (n * dt) - 1e-12) & (f <= 1.0 / shortest + 1e-12)
    s = np.mean(ps, axis=0)[band]
    m0, m1 = float(s.sum()), float((f[band] * s).sum())
    return m0 / m1 if m1 > 0 else math.nan


def lag_of(up: np.ndarray, down: np.ndarray, dt: float, max_lag: float) -> float:
    """Lag (s) by which ``up`` follows ``down`` (positive: down leads), the parabola-refined peak of
    their normalized cross-correlation of the detrended series within +-max_lag."""
    a, b = _detrend(np.asarray(up, float)), _detrend(np.asarray(down, float))
    a, b = a - a.mean(), b - b.mean()
    n = a.size
    m = min(int(max_lag / dt), n - 2)
    lags = np.arange(-m, m + 1)
    sa, sb = np.sqrt(np.dot(a, a)), np.sqrt(np.dot(b, b))
    if sa <= 0 or sb <= 0:
        return math.nan
    # c[k] = sum_t a[t + k] b[t]: up at t + k matches down at t
    c = np.array([np.dot(a[k:], b[: n - k]) if k >= 0 else np.dot(a[: n + k], b[-k:]) for k in lags]) / (sa * sb)
    i = int(np.argmax(c))
    return (_parabola(c, i) - m) * dt


def _ticks(t: np.ndarray) -> np.ndarray:
    """Sample times as integer milliseconds (exact keys for same-time and 1 s-later look-ups)."""
    return np.round(np.asarray(t, float) * 1000.0).astype(np.int64)


def _lagged(vid, t, inside, lag: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of samples of one vehicle with j exactly ``lag`` s after i, both ``inside``."""
    ms = _ticks(t)
    span = int(ms.max() - ms.min()) + 2 * int(round(lag * 1000.0)) + 1
    key = vid.astype(np.int64) * span + (ms - ms.min())
    order = np.argsort(key, kind="stable")
    ks = key[order]
    want = key + int(round(lag * 1000.0))
    j = np.minimum(np.searchsorted(ks, want), ks.size - 1)
    ok = ks[j] == want
    later = order[j]
    m = ok & inside & inside[later]
    return np.flatnonzero(m), later[m]


def accelerations(vid, t, v, inside, lag: float = ACC_LAG) -> np.ndarray:
    """a = (v(t + lag) - v(t)) / lag (m/s^2) per vehicle, for every sample t whose vehicle has a sample
    exactly lag later, both samples ``inside`` (the vehicle in the window over the whole lag).
    vid: integer vehicle codes; the samples in any order."""
    i, j = _lagged(vid, t, inside, lag)
    return (v[j] - v[i]) / lag


SPEED_BANDS = (0.0, 4.0, 8.0, 12.0, math.inf)  # m/s: edges of the bands of ``speed_bands``


def accelerations_with_speed(vid, t, v, inside, lag: float = ACC_LAG) -> tuple[np.ndarray, np.ndarray]:
    """The accelerations of ``accelerations`` and the mean speed over each one's lag (m/s)."""
    i, j = _lagged(vid, t, inside, lag)
    return (v[j] - v[i]) / lag, 0.5 * (v[i] + v[j])


def speed_bands(a, speed, bands=SPEED_BANDS) -> list[dict]:
    """Accelerations a grouped by their speed: per band [lo, hi) m/s its share of the samples, their
    std (m/s^2) and the share decelerating harder than 2 m/s^2 (NaN in a band without samples).
    Where a plant's braking and acceleration spread differ from the data's: in queues, in the waves'
    fronts or in free flow."""
    a, speed = np.asarray(a, float), np.asarray(speed, float)
    out = []
    for lo, hi in zip(bands[:-1], bands[1:]):
        k = (speed >= lo) & (speed < hi)
        n = int(k.sum())
        out.append({"v_lo_m_s": lo, "v_hi_m_s": hi if math.isfinite(hi) else None, "samples": n,
                    "share": n / a.size if a.size else math.nan,
                    "acc_std_m_s2": float(np.std(a[k])) if n > 1 else math.nan,
                    "decel_gt2_share": float(np.mean(a[k] < -2.0)) if n else math.nan})
    return out


def leaders(t, x, lane, follower: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (follower sample, its leader's sample) for every ``follower`` sample that has one: the
    nearest sample ahead in the same lane at the same time (x is the front position). A follower with no
    sample ahead (the lane ahead empty as far as the samples reach) has none."""
    ms = _ticks(t)
    o = np.lexsort((x, lane, ms))  # by time, then lane, then position
    grp = (ms[o][1:] == ms[o][:-1]) & (lane[o][1:] == lane[o][:-1])
    f, lead = o[:-1][grp], o[1:][grp]
    keep = follower[f]
    return f[keep], lead[keep]


def time_headways(t, x, v, lane, follower: np.ndarray) -> np.ndarray:
    """Time headway (s) of every ``follower`` sample: spacing to its leader (``leaders``, front to front)
    / its own speed."""
    f, lead = leaders(t, x, lane, follower)
    return (x[lead] - x[f]) / v[f]


SPACING_BANDS = (2.0, 4.0, 6.0, 8.0, 10.0, 12.0)  # m/s: edges of the bands of ``spacing_bands``


def spacing_bands(t, x, v, lane, follower: np.ndarray, bands=SPACING_BANDS) -> list[dict]:
    """The spacings (front to front, m) of the ``follower`` samples to their leaders (``leaders``) grouped
    by the follower's speed: per band [lo, hi) m/s the number of samples, the 15th percentile, median,
    mean and 85th percentile (NaN in a band without samples). A plant whose drivers keep the data's
    typical spacing at each speed but not its long gaps is denser than the data by the mean's shortfall."""
    f, lead = leaders(t, x, lane, follower)
    s, u = x[lead] - x[f], v[f]
    out = []
    for lo, hi in zip(bands[:-1], bands[1:]):
        k = s[(u >= lo) & (u < hi)]
        q = np.quantile(k, [0.15, 0.5, 0.85]) if k.size else [math.nan] * 3
        out.append({"v_lo_m_s": lo, "v_hi_m_s": hi, "samples": int(k.size), "p15_m": float(q[0]),
                    "median_m": float(q[1]), "mean_m": float(k.mean()) if k.size else math.nan, "p85_m": float(q[2])})
    return out


def lane_changes(vid, t, lane, inside) -> int:
    """Lane changes: consecutive samples (in time) of one vehicle, both ``inside``, with different lane
    labels."""
    o = np.lexsort((t, vid))
    same = (vid[o][1:] == vid[o][:-1]) & inside[o][1:] & inside[o][:-1]
    return int(np.count_nonzero(same & (lane[o][1:] != lane[o][:-1])))


def micro_stats(vid, t, x, v, lane, inside, distance_m: float) -> dict:
    """The microscopic statistics (module docstring) of trajectory samples: ``inside`` marks the samples
    in the window, distance_m is the distance travelled in it (m, Edie's total). vid: integer codes."""
    a = accelerations(vid, t, v, inside)
    h = time_headways(t, x, v, lane, inside & (v > V_MOVING) & (v < V_CONGESTED))
    out = {f"decel_gt{th:g}_share".replace(".", "_"): float(np.mean(a < -th)) if a.size else math.nan
           for th in DECEL_THRESHOLDS}
    out["acc_std_m_s2"] = float(np.std(a)) if a.size else math.nan
    out["headway_median_s"] = float(np.median(h)) if h.size else math.nan
    out["headway_p15_s"] = float(np.quantile(h, 0.15)) if h.size else math.nan
    km = distance_m / 1000.0
    out["lane_changes_per_veh_km"] = lane_changes(vid, t, lane, inside) / km if km > 0 else math.nan
    out["acc_samples"], out["headway_samples"] = int(a.size), int(h.size)
    return out


def realism_stats(vehicle_id, t, x, lane, window: RealismWindow, v=None) -> dict:
    """The realism statistics (module docstring) of trajectory samples on ``window``.

    vehicle_id, t (s), x (m), lane, v (m/s): 1-D arrays of the same length (lane labels any integers).
    Returns the statistics (``STAT_KEYS``, and ``MICRO_KEYS`` from the speeds v: NaN without them)
    plus ``lanes``, ``cells`` (n_t, n_x), ``empty_share``, ``acc_samples``, ``headway_samples`` and
    ``window``."""
    vid, t, x = np.asarray(vehicle_id), np.asarray(t, float), np.asarray(x, float)
    lane, speed = np.asarray(lane), None if v is None else np.asarray(v, float)
    if not (vid.shape == t.shape == x.shape == lane.shape) or t.ndim != 1 or (v is not None and speed.shape != t.shape):
        raise ValueError("vehicle_id, t, x, lane (and v) must be 1-D arrays of the same length")
    w = window
    f = edie_fields(vid, t, x, w.x_edges, w.t_edges)
    inside = w.contains(x, t)
    n_lanes = w.lanes or int(np.unique(lane[inside]).size)
    if n_lanes < 1 or float(f.tts.sum()) <= 0:
        raise ValueError(f"no vehicle in the realism window x [{w.x0}, {w.x1}] m, t [{w.t0}, {w.t1}] s")
    area = f.area
    rho, q, v = f.density, f.flow, f.speed  # (n_t, n_x), pooled lanes
    speed_mean = float(f.ttd.sum() / f.tts.sum())
    ok = np.isfinite(v)
    vf = np.column_stack([_fill_time(v[:, j]) for j in range(v.shape[1])])
    cols = [j for j in range(v.shape[1]) if np.isfinite(vf[:, j]).all()]
    std = [float(np.std(vf[:, j])) for j in cols]
    series = [vf[:, j] for j in cols]
    period = spectral_period(series, w.dt)
    per = np.array([spectral_period([y], w.dt) for y in series] or [math.nan])
    xc = f.x_centres
    num = den = 0.0
    for a in cols:
        for b in cols:
            if xc[b] > xc[a]:
                tau = lag_of(vf[:, a], vf[:, b], w.dt, w.max_lag)
                if math.isfinite(tau):
                    d = xc[b] - xc[a]
                    num += d * d
                    den += d * tau
    c = -num / den if den != 0 else math.nan
    qm = float(f.ttd.sum() / area.sum())
    if speed is not None:
        micro = micro_stats(np.unique(vid, return_inverse=True)[1], t, x, speed, lane, inside, float(f.ttd.sum()))
    else:
        micro = {**dict.fromkeys(MICRO_KEYS, math.nan), "acc_samples": 0, "headway_samples": 0}
    return {
        "density_veh_km_lane": float(f.tts.sum() / area.sum()) / n_lanes * 1000.0,
        "flow_veh_h_lane": qm / n_lanes * 3600.0,
        "speed_kmh": speed_mean * KMH,
        "speed_std_kmh": float(np.median(std)) * KMH if std else math.nan,
        "slow_share": float(np.mean(v[ok] < w.v_slow)) if ok.any() else math.nan,
        "period_s": period,
        "period_median_s": float(np.nanmedian(per)) if np.isfinite(per).any() else math.nan,
        "period_acf_s": acf_period(series, w.dt),
        "wave_speed_kmh": c * KMH,
        "fd_flow_cv": float(np.std(q) / np.mean(q)) if np.mean(q) > 0 else math.nan,
        **micro,
        "lanes": n_lanes,
        "cells": [int(rho.shape[0]), int(rho.shape[1])],
        "empty_share": float(1.0 - ok.mean()),
        "window": w.to_dict(),
    }


def ratios(model: dict, real: dict) -> dict:
    """model / real for every compared statistic (``RATIO_KEYS``; NaN where undefined)."""
    out = {}
    for k in RATIO_KEYS:
        a, b = model.get(k, math.nan), real.get(k, math.nan)
        out[k] = float(a / b) if (math.isfinite(a) and math.isfinite(b) and b != 0) else math.nan
    return out


RATIO_RANGE = (0.8, 1.25)  # the target band of every ratio SUMO / I-80


def in_range(v) -> bool:
    """A ratio inside ``RATIO_RANGE`` (an undefined one is not)."""
    return v is not None and math.isfinite(v) and RATIO_RANGE[0] <= v <= RATIO_RANGE[1]


BOOTSTRAP = 2000  # resamples of the seeds for the median's interval


def median_ci(values, level: float = 0.95, n_boot: int = BOOTSTRAP, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of the median of ``values`` (one per seed; the seeds resampled with
    replacement, seeded: the same values give the same interval); NaN with fewer than 3 finite values."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 3:
        return math.nan, math.nan
    meds = np.median(np.random.default_rng(seed).choice(v, size=(n_boot, v.size), replace=True), axis=1)
    a = 0.5 * (1.0 - level)
    return float(np.quantile(meds, a)), float(np.quantile(meds, 1.0 - a))


def median_ratios(rows: list[dict]) -> dict:
    """Per statistic (``RATIO_KEYS``) the median of the seeds' ratios (one ratio dict per seed) where it is
    defined on some seed, else nan: what the many-seed targets are checked on."""
    out = {}
    for k in RATIO_KEYS:
        v = np.array([math.nan if r.get(k) is None else r[k] for r in rows], dtype=float)
        out[k] = float(np.nanmedian(v)) if np.isfinite(v).any() else math.nan
    return out


def seed_spread(rows: list[dict]) -> dict:
    """The seed-to-seed spread of ratio dicts (one per seed, ``ratios``): per statistic (``RATIO_KEYS``) the
    median with its 95 % bootstrap interval over the seeds (``median_ci``), minimum and maximum over the
    seeds where it is defined and on how many seeds it lies in ``RATIO_RANGE`` (an undefined ratio counts
    as outside; the microscopic ones only when a row has them); ``all_in_range_seeds``: seeds with all
    eight macroscopic statistics (``STAT_KEYS``) in range."""
    out = {}
    for k in (*STAT_KEYS, *(k for k in MICRO_KEYS if any(k in r for r in rows))):
        v = np.array([r.get(k) if r.get(k) is not None else math.nan for r in rows], dtype=float)
        fin = v[np.isfinite(v)]
        out[k] = {"median": float(np.median(fin)) if fin.size else math.nan,
                  "median_ci95": list(median_ci(fin)),
                  "min": float(fin.min()) if fin.size else math.nan,
                  "max": float(fin.max()) if fin.size else math.nan,
                  "in_range": int(sum(in_range(x) for x in v))}
    out["all_in_range_seeds"] = int(sum(all(in_range(r[k]) for k in STAT_KEYS) for r in rows))
    return out


# Targets of the SUMO plant against I-80: statistic -> (kind, low, high). "ratio": SUMO / I-80 in [low, high];
# "value": SUMO's own value in [low, high] (shares as fractions, events per 100 vehicle-km). The headway
# and lane-change statistics are compared (ratios) but have no target.
TARGETS = {
    **{k: ("ratio", 0.85, 1.18) for k in STAT_KEYS},
    "decel_gt2_share": ("ratio", 0.5, 2.0),
    "decel_gt3_share": ("ratio", 0.5, 2.0),
    "decel_gt4_5_share": ("value", 0.0, 0.0005),
    "acc_std_m_s2": ("ratio", 0.8, 1.25),
    "collisions_per_100_veh_km": ("value", 0.0, 0.0),
    "emergency_braking_per_100_veh_km": ("value", 0.0, 1.0),
}


def target_confidence(spread: dict) -> dict:
    """Per ratio target (``TARGETS``): where the 95 % interval of the median over the seeds lies against the
    band: "inside" (met however the seeds fall), "outside" (missed however they fall) or "straddles"
    (these seeds cannot tell); None without an interval."""
    out = {}
    for k, (kind, lo, hi) in TARGETS.items():
        ci = spread.get(k, {}).get("median_ci95")
        if kind != "ratio" or ci is None or not all(math.isfinite(c) for c in ci):
            continue
        out[k] = "inside" if lo <= ci[0] and ci[1] <= hi else "outside" if ci[1] < lo or ci[0] > hi else "straddles"
    return out


def check_targets(ratio: dict, sumo: dict) -> dict:
    """Every target of ``TARGETS`` on a ratio dict (``ratios``) and SUMO's statistics: per statistic its
    kind, range, the value checked and whether it passes (an undefined value fails); ``all_within_targets``."""
    out = {}
    for k, (kind, lo, hi) in TARGETS.items():
        v = (ratio if kind == "ratio" else sumo).get(k)
        ok = v is not None and math.isfinite(v) and lo <= v <= hi
        out[k] = {"kind": kind, "range": [lo, hi], "value": v, "pass": bool(ok)}
    return {"targets": out, "all_within_targets": all(t["pass"] for t in out.values())}


SEED_KEYS = (*RATIO_KEYS, "period_acf_s", *EVENT_KEYS, "emergency_braking", "collisions", "veh_km_net")


def seed_summary(rows: list[dict]) -> dict:
    """SUMO's statistics over seeds (one dict per seed, ``sumo_stats``): the median of every compared
    statistic, and the event rates pooled, events over all seeds / their vehicle-km (a median of rare
    counts would hide them); ``emergency_braking``, ``collisions`` and ``veh_km_net`` are the sums."""
    def col(k):
        return np.array([r.get(k) if r.get(k) is not None else math.nan for r in rows], dtype=float)

    out = {k: float(np.nanmedian(col(k))) if np.isfinite(col(k)).any() else math.nan
           for k in (*RATIO_KEYS, "period_acf_s")}
    for k in ("emergency_braking", "collisions", "veh_km_net"):
        out[k] = float(np.sum(col(k)))
    km = out["veh_km_net"]
    for k, n in zip(EVENT_KEYS, ("emergency_braking", "collisions")):
        out[k] = 100.0 * out[n] / km if km > 0 else math.nan
    return out


# ---------------------------------------------------------------------------------------------
# the two data sources

I80_FILE = "data/ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"
# The stretch of camera 6 that every trajectory covers, lanes 1-6, 1000 s. The file spans 378.7-462.8 m, but
# the trajectories do not: every one starts by 382.6 m, and 99 % run past 445 m (half end before 454 m, 5 %
# before 447 m), so Edie cells beyond about 445 m miss the ends of most trajectories (``i80_coverage``).
# A window reaching 460 m (the file's whole span) would have a last cell holding only part of the vehicles'
# time there: density, flow and flow spread 7 %, 8 % and 41 % off (docs/sumo.md, "The I-80 window").
I80_WINDOW = RealismWindow(383.0, 443.0, 1.0, 1001.0)
SUMO_SPOTS = (0.3, 0.5, 0.7)  # window centres as fractions of the segment length
SUMO_WINDOW_LENGTH = 60.0  # m, as I80_WINDOW
SUMO_DURATION = 1000.0  # s after the warm-up, as I80_WINDOW


def _read_i80(path: str | None):
    """(path, trajectories) of the I-80 extract, lanes 1-6 (the shipped file when path is None)."""
    from pathlib import Path  # noqa: PLC0415

    from calibration.readers import read_trajectories  # lazy: pandas + pyarrow (about 1 s) only to read the I-80 file  # noqa: PLC0415

    p = Path(path) if path else Path(__file__).resolve().parents[2] / I80_FILE
    return p, read_trajectories(p, lanes="1-6")


def i80_stats(path: str | None = None) -> dict:
    """The statistics of the shipped NGSIM I-80 extract (lanes 1-6) on ``I80_WINDOW``; ``source``: the file,
    the shipped one by its path in the repository (so that reports made in any clone agree)."""
    p, tr = _read_i80(path)
    return {**realism_stats(tr.vehicle_id, tr.t, tr.x, tr.lane, I80_WINDOW, v=tr.v), **dict.fromkeys(EVENT_KEYS),
            "source": I80_FILE if path is None else str(path)}


def i80_coverage(path: str | None = None, window: RealismWindow = I80_WINDOW) -> dict:
    """How much of ``window``'s road the shipped I-80 trajectories cover: of the vehicles seen inside it
    (lanes 1-6, within its times, not cut by the file's first or last second), the share whose samples
    begin at or before x0 and the share whose samples run to x1 or beyond, and the quantiles of where
    the trajectories begin and end (m). (``calibration.calibrate.observed_window`` picks the FD
    calibration's window from the same per-vehicle extents.)"""
    _, tr = _read_i80(path)
    first = np.flatnonzero(np.r_[True, tr.vehicle_id[1:] != tr.vehicle_id[:-1]])  # samples grouped by vehicle
    lo, hi = np.minimum.reduceat(tr.x, first), np.maximum.reduceat(tr.x, first)
    t_lo, t_hi = np.minimum.reduceat(tr.t, first), np.maximum.reduceat(tr.t, first)
    t0, t1 = float(tr.t.min()), float(tr.t.max())
    seen = (hi > window.x0) & (lo < window.x1) & (t_lo > max(window.t0, t0) + 1.0) & (t_hi < min(window.t1, t1) - 1.0)
    q = [0.0, 0.01, 0.05, 0.5, 0.95, 0.99, 1.0]
    return {"vehicles": int(seen.sum()), "share_from_x0": float(np.mean(lo[seen] <= window.x0)),
            "share_to_x1": float(np.mean(hi[seen] >= window.x1)),
            "start_x_quantiles": dict(zip(map(str, q), np.quantile(lo[seen], q).tolist())),
            "end_x_quantiles": dict(zip(map(str, q), np.quantile(hi[seen], q).tolist()))}


def spot_windows(L: float, T: float, length: float = SUMO_WINDOW_LENGTH, spots=SUMO_SPOTS) -> list[RealismWindow]:
    return [RealismWindow(s * L - length / 2, s * L + length / 2, 0.0, T) for s in spots]


def trajectory_stats(traj: dict, L: float, T: float, spots=SUMO_SPOTS) -> dict:
    """Statistics of SUMO trajectory samples (``run_sumo(..., keep_trajectories=True).extras["trajectories"]``)
    at each spot of the segment (length L) over [0, T]; the result's statistics are the medians over
    the spots, ``spots`` holds each spot's own."""
    keep = traj["lane"] >= 0  # mainline lanes only (the acceleration lane is beyond the segment anyway)
    vid, t, x, v, lane = (traj[k][keep] for k in ("vehicle_id", "t", "x", "v", "lane"))
    vid = np.unique(vid, return_inverse=True)[1]  # integer codes once (the spots sort them)
    per = [realism_stats(vid, t, x, lane, w, v=v) for w in spot_windows(L, T, spots=spots)]
    out = {k: float(np.nanmedian([p[k] for p in per])) if any(math.isfinite(p[k]) for p in per) else math.nan
           for k in (*RATIO_KEYS, "period_acf_s")}
    out["spots"] = per
    return out


def event_rates(totals: dict) -> dict:
    """SUMO's emergency braking and collisions (the plant's totals since control start; both counted by
    SUMO over the whole network) per 100 vehicle-km of the whole network (``ttd_net``)."""
    km = float(totals.get("ttd_net", math.nan)) / 1000.0
    eb, col = float(totals["emergency_braking"]), float(totals["collisions"])
    ok = math.isfinite(km) and km > 0
    return {"emergency_braking": eb, "collisions": col, "veh_km_net": km,
            "emergency_braking_per_100_veh_km": 100.0 * eb / km if ok else math.nan,
            "collisions_per_100_veh_km": 100.0 * col / km if ok else math.nan}


def sumo_stats(config, seed: int = 0, T: float = SUMO_DURATION, dt: float = 20.0, isolated: bool = True) -> dict:
    """Open loop of a SUMO plant config (constant command = its warm-up command), T s after the
    warm-up, statistics at the ``SUMO_SPOTS`` (``trajectory_stats``) plus run figures: the mean
    speed of the last 100 m of the segment (``end_speed_kmh``: is the segment end congested?) and the
    achieved outflow (veh/h). isolated: run SUMO in a child process (libsumo: one run per process)."""
    run = run_sumo_isolated if isolated else run_sumo
    out = run(config, ConstantOutflow(config.q_warmup), T=T, dt=dt, seed=seed, keep_trajectories=True)
    L = config.network.segment_length
    res = trajectory_stats(out.extras["trajectories"], L, T)
    v = out.extras["v_fine"]
    xs = out.x
    res["end_speed_kmh"] = float(np.nanmean(v[:, xs >= L - 100.0])) * KMH
    res["segment_speed_kmh"] = float(np.nanmean(v)) * KMH
    res["outflow_veh_h"] = float(np.mean(out.q_out)) * 3600.0
    res.update(event_rates(out.extras["totals"]))
    res["seed"] = int(seed)
    res["T_s"] = T
    res["wall_s"] = out.meta["timings"]["wall_s"]
    return res

"""The compiled inner loops of ``estimation.SceneEstimator``: one-decision predictions under
every hypothesis, and the per-track Bayes and Kalman updates (the equations are in
``estimation.py``; this file only computes them).

Compiled (numba, cached on disk) because the estimator runs inside the planner's decision
budget: in numpy the same arithmetic on 8 tracks was ~0.5 ms of small-array overhead.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .dynamics import advance_env


@numba.njit(cache=True, nogil=True, inline="always")
def _step_hypotheses(
    ego_s: float, ego_v: float, ego_accel: float,
    x: np.ndarray,                            # [n, 2, G, 2] per-hypothesis (d, v)
    v0: np.ndarray,
    hyp: np.ndarray,                          # [n] hypothesis index k = b * G + g per track
    es: np.ndarray, ev: np.ndarray, d_row: np.ndarray, v_row: np.ndarray,
    v0_row: np.ndarray, b_row: np.ndarray, acc: np.ndarray, sensitive: np.ndarray,
    no_margin: np.ndarray, table_lo: np.ndarray, table_hi: np.ndarray, params: np.ndarray,
) -> None:
    """One decision of the tracks from their estimates, track j under hypothesis ``hyp[j]``;
    the result is left in ``d_row``, ``v_row`` (scratch rows of one environment)."""
    g = v0.shape[1]
    es[0] = ego_s
    ev[0] = ego_v
    for j in range(x.shape[0]):
        b, gi = hyp[j] // g, hyp[j] % g
        d_row[0, j] = x[j, b, gi, 0]
        v_row[0, j] = x[j, b, gi, 1]
        v0_row[0, j] = v0[j, gi]
        b_row[0, j] = b
    advance_env(0, es, ev, d_row, v_row, v0_row, b_row, ego_accel, table_lo, table_hi,
                params, acc, sensitive, no_margin, no_margin)


@numba.njit(cache=True, nogil=True)
def predict_hypotheses(
    ego_s: float, ego_v: float, ego_accel: float,
    x: np.ndarray,            # [n, 2, G, 2] previous (d, v) estimate under each hypothesis
    var: np.ndarray,          # [n, 2, G, 2] their variances
    v0: np.ndarray,           # [n, G] desired-speed hypotheses
    w: np.ndarray,            # [n, 2, G] prior weights of (b, v0_g)
    z: np.ndarray,            # [n, 2] new readings (NaN: none)
    z_var: np.ndarray,        # [n, 2] their noise variances
    q: np.ndarray,            # [2] model error variances (d, v) over one decision
    table_lo: np.ndarray, table_hi: np.ndarray, params: np.ndarray,
    pred: np.ndarray,         # [n, 2, G, 2] out: (d, v) of track i under (b, g)
) -> None:
    """Stage 1: every track under hypothesis k at once, to find each track's best fit to its
    new reading. Stage 2: track i under each hypothesis (from its own state under it), its
    leaders at their best fit (a collision with a follower, which would freeze the scene in
    the simulator, is not seen there: that decision ends the episode anyway)."""
    n, g = v0.shape
    h = 2 * g
    es = np.empty(1)
    ev = np.empty(1)
    d_row = np.empty((1, n))
    v_row = np.empty((1, n))
    v0_row = np.empty((1, n))
    b_row = np.empty((1, n), dtype=np.int8)
    acc = np.empty(n)
    sensitive = np.empty(n, dtype=np.bool_)
    no_margin = np.zeros(n)
    hyp = np.empty(n, dtype=np.int64)
    best = np.zeros(n, dtype=np.int64)
    best_score = np.full(n, -np.inf)
    for k in range(h):
        b, gi = k // g, k % g
        hyp[:] = k
        _step_hypotheses(ego_s, ego_v, ego_accel, x, v0, hyp, es, ev, d_row, v_row, v0_row,
                         b_row, acc, sensitive, no_margin, table_lo, table_hi, params)
        for i in range(n):
            score = math.log(max(w[i, b, gi], 1e-300))
            if not math.isnan(z[i, 0]):
                ed = z[i, 0] - d_row[0, i]
                evv = z[i, 1] - v_row[0, i]
                score -= 0.5 * (ed * ed / (var[i, b, gi, 0] + q[0] + z_var[i, 0])
                                + evv * evv / (var[i, b, gi, 1] + q[1] + z_var[i, 1]))
            if score > best_score[i]:
                best_score[i] = score
                best[i] = k
    for i in range(n):
        # Followers never move a leader: track i's row needs the tracks up to i only.
        m = i + 1
        for k in range(h):
            hyp[:] = best
            hyp[i] = k
            _step_hypotheses(ego_s, ego_v, ego_accel, x[:m], v0[:m], hyp[:m], es, ev,
                             d_row[:, :m], v_row[:, :m], v0_row[:, :m], b_row[:, :m], acc[:m],
                             sensitive[:m], no_margin[:m], table_lo, table_hi, params)
            pred[i, k // g, k % g, 0] = d_row[0, i]
            pred[i, k // g, k % g, 1] = v_row[0, i]


@numba.njit(cache=True, nogil=True)
def update_tracks(
    pred: np.ndarray,         # [m, 2, G, 2] predictions of the tracks that have a reading
    z: np.ndarray,            # [m, 2] their readings
    r: np.ndarray,            # [m, 2] reading noise variances
    cov: np.ndarray,          # [m, 2, G, 2, 2] previous covariance under each hypothesis
    w: np.ndarray,            # [m, 2, G] in: prior weights; out: posterior (in place)
    dt: float, q: np.ndarray, log_kappa: float, p_floor: float, raw_state: bool,
    x_out: np.ndarray,        # [m, 2, G, 2] out: state estimate under each hypothesis
    cov_out: np.ndarray,      # [m, 2, G, 2, 2] out
    innov_out: np.ndarray,    # [m, 5] out: of the hypothesis with the smallest normalised
                              #     innovation squared nu = (z - x_h)^T S_h^-1 (z - x_h): nu,
                              #     the innovation (d, v) and A_h's diagonal (d, v)
) -> None:
    """Robust Bayes over the hypotheses, and each hypothesis's own Kalman correction.
    ``raw_state``: the state is the reading itself (the privileged ablation)."""
    m, _, g, _ = pred.shape
    log_l = np.empty((2, g))
    for t in range(m):
        top = -np.inf
        innov_out[t, 0] = np.inf
        for b in range(2):
            for gi in range(g):
                # Propagated covariance A = F P F^T + Q, F = [[1, -dt], [0, 1]].
                p00, p01, p11 = cov[t, b, gi, 0, 0], cov[t, b, gi, 0, 1], cov[t, b, gi, 1, 1]
                a00 = p00 - 2.0 * dt * p01 + dt * dt * p11 + q[0]
                a01 = p01 - dt * p11
                a11 = p11 + q[1]
                s00, s01, s11 = a00 + r[t, 0], a01, a11 + r[t, 1]
                det = s00 * s11 - s01 * s01
                i00, i01, i11 = s11 / det, -s01 / det, s00 / det
                e0 = z[t, 0] - pred[t, b, gi, 0]
                e1 = z[t, 1] - pred[t, b, gi, 1]
                nis = e0 * e0 * i00 + 2.0 * e0 * e1 * i01 + e1 * e1 * i11
                if nis < innov_out[t, 0]:
                    innov_out[t, 0] = nis
                    innov_out[t, 1] = e0
                    innov_out[t, 2] = e1
                    innov_out[t, 3] = a00
                    innov_out[t, 4] = a11
                val = -0.5 * (nis + math.log(det))
                log_l[b, gi] = val
                if val > top:
                    top = val
                if raw_state:
                    x_out[t, b, gi, 0], x_out[t, b, gi, 1] = z[t, 0], z[t, 1]
                    cov_out[t, b, gi, 0, 0], cov_out[t, b, gi, 1, 1] = r[t, 0], r[t, 1]
                    cov_out[t, b, gi, 0, 1] = cov_out[t, b, gi, 1, 0] = 0.0
                    continue
                # This hypothesis's Kalman correction: K = A S^-1.
                k00 = a00 * i00 + a01 * i01
                k01 = a00 * i01 + a01 * i11
                k10 = a01 * i00 + a11 * i01
                k11 = a01 * i01 + a11 * i11
                n0 = pred[t, b, gi, 0] + k00 * e0 + k01 * e1
                n1 = pred[t, b, gi, 1] + k10 * e0 + k11 * e1
                c00 = (1.0 - k00) * a00 - k01 * a01
                c01 = (1.0 - k00) * a01 - k01 * a11
                c11 = -k10 * a01 + (1.0 - k11) * a11
                # An exact reading is the state, bit for bit (the gain is 1 only up to
                # round-off).
                if r[t, 0] == 0.0:
                    n0 = z[t, 0]
                    c00 = 0.0
                    c01 = 0.0
                if r[t, 1] == 0.0:
                    n1 = z[t, 1]
                    c11 = 0.0
                    c01 = 0.0
                x_out[t, b, gi, 0] = n0
                x_out[t, b, gi, 1] = max(n1, 0.0)
                cov_out[t, b, gi, 0, 0] = c00
                cov_out[t, b, gi, 0, 1] = c01
                cov_out[t, b, gi, 1, 0] = c01
                cov_out[t, b, gi, 1, 1] = c11
        # One reading moves the odds by at most kappa; then the posterior, normalised.
        best = -np.inf
        for b in range(2):
            for gi in range(g):
                lw = math.log(max(w[t, b, gi], 1e-300)) + max(log_l[b, gi], top - log_kappa)
                log_l[b, gi] = lw
                if lw > best:
                    best = lw
        total = 0.0
        for b in range(2):
            for gi in range(g):
                val = math.exp(log_l[b, gi] - best)
                w[t, b, gi] = val
                total += val
        p_b = np.zeros(2)
        for b in range(2):
            for gi in range(g):
                w[t, b, gi] /= total
                p_b[b] += w[t, b, gi]
        # No behaviour below p_floor: later evidence can revive it.
        lo = 0 if p_b[0] < p_b[1] else 1
        if p_b[lo] < p_floor:
            for gi in range(g):
                w[t, lo, gi] = (w[t, lo, gi] / p_b[lo] * p_floor if p_b[lo] > 0.0
                                else p_floor / g)
                w[t, 1 - lo, gi] *= (1.0 - p_floor) / p_b[1 - lo]


@numba.njit(cache=True, nogil=True)
def summarize_tracks(
    x: np.ndarray,            # [n, 2, G, 2] state under each hypothesis
    cov: np.ndarray,          # [n, 2, G, 2, 2]
    w: np.ndarray,            # [n, 2, G] posterior
    mean: np.ndarray,         # [n, 2] out: the mixture's (d, v)
    by_b: np.ndarray,         # [n, 2, 2] out: (d, v) given each behaviour
    var: np.ndarray,          # [n, 2] out: (d, v) variances within a behaviour, averaged
) -> None:
    """The mixture's moments. Means are offsets from the first hypothesis, so that equal
    hypotheses give their value exactly."""
    n, _, g, _ = x.shape
    for t in range(n):
        for c in range(2):
            base = x[t, 0, 0, c]
            acc = 0.0
            for b in range(2):
                for gi in range(g):
                    acc += w[t, b, gi] * (x[t, b, gi, c] - base)
            mean[t, c] = base + acc
            var[t, c] = 0.0
        for b in range(2):
            p_b = 0.0
            for gi in range(g):
                p_b += w[t, b, gi]
            p_b = max(p_b, 1e-300)
            for c in range(2):
                base = x[t, b, 0, c]
                acc = 0.0
                for gi in range(g):
                    acc += w[t, b, gi] * (x[t, b, gi, c] - base)
                m = base + acc / p_b
                by_b[t, b, c] = m
                spread = 0.0
                for gi in range(g):
                    dev = x[t, b, gi, c] - m
                    spread += w[t, b, gi] * (cov[t, b, gi, c, c] + dev * dev)
                var[t, c] += spread          # = p_b * (within-behaviour variance)

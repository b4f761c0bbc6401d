"""What the planner cannot see, estimated from what the ego perceives.

The planner's rollouts need each target's exact position d_i, speed v_i, desired (cruise) speed
v0_i and behaviour b_i; the sensors report only noisy (d_i, v_i) of the targets in range
(``perception.PerceivedScene``). ``SceneEstimator`` keeps, for every perceived target (a
*track*, by its id), a joint posterior over its hidden driver model h = (b, v0) on a small set
of hypotheses — b in {cooperative, aggressive} times G desired speeds — together with a Gaussian
estimate of its kinematic state x = (d, v):

    prediction    x_h = f(x_prev, h, a)           one decision of the scenario's own dynamics
                                                  (``Simulator.step``) under hypothesis h, from
                                                  the previous estimate, with the ego's applied
                                                  action a; the other targets at their most
                                                  probable hypothesis
    likelihood    L_h = N(z; x_h, S),  S = F P F^T + Q + R
                  log L_h >= max_h' log L_h' - log(kappa)      (robust: one reading changes
                                                  odds by at most kappa, max_likelihood_ratio)
    posterior     w_h <- w_h L_h / sum_h' w_h' L_h'
                  p(b) = sum_v0 w_(b, v0), floored at P_FLOOR, so no behaviour ever dies
    state         x_pred = sum_h w_h x_h,  P_pred = F P F^T + Q + sum_h w_h (x_h - x_pred)(.)^T
                  K = P_pred (P_pred + R)^-1,  x = x_pred + K (z - x_pred),  P = (I - K) P_pred

with z the perceived (d, v), R its noise covariance (from the scene), Q the model's error over
one decision (``belief.model_*_std``) and F = [[1, -dt], [0, 1]]. With exact perception (R = 0)
the state is the reading itself and the belief is decided within two readings of a revealing
motion.

Desired speeds: targets spawn cruising at their desired speed (the scenario's p(s_0)), so at a
track's first reading at decision 0 the prior of v0 is N(v_obs, sigma_v^2) truncated to the
scenario's range; a track first seen later starts from the scenario's uniform prior. Its G
hypotheses are that prior's quantile mid-points. The rollouts use the posterior mean of v0
(the same for both behaviours, which keeps the rollout engine's sharing exact).

``belief.update = consistency`` replaces the likelihood by the paper's epsilon_v filter
(appendix A.4): a behaviour stays possible while some hypothesis of it predicts the perceived
speed within epsilon_v; p(mu | tau) is uniform over what is left.

``privileged=True`` is the ablation that knows what no vehicle knows: every target (also out of
range), its true desired speed, no filtering (the readings as they are), and the epsilon_v
filter — the planner without the perception boundary.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import model_error
from .belief import Belief
from .estimation_kernel import predict_hypotheses, summarize_tracks, update_tracks
from .model_error import ModelErrorReport
from .perception import PerceivedScene
from .simulator import SimState, Simulator

FloatArray = NDArray[np.float64]
P_FLOOR = 1e-6        # no behaviour's probability falls below this: evidence can revive it
V0_FLOOR = 0.5        # m/s: no desired-speed hypothesis below this (the IDM divides by it)
_PRIOR_GRID = 481     # points of the fine grid the spawn posterior's quantiles are read from


@dataclass(frozen=True)
class SceneEstimate:
    """The planner's model of the scene at one decision (targets in lane order)."""

    state: SimState                 # [1, n]: estimated d, v, desired speeds; behaviour unset
    belief: Belief                  # over the same n targets
    target_id: NDArray[np.int64]    # [n] track ids
    d_std_m: FloatArray             # [n] posterior standard deviations given the behaviour
    v_std_mps: FloatArray           # [n]
    d_by_behaviour_m: FloatArray    # [n, 2] the estimate of d given b = 0, 1
    v_by_behaviour_mps: FloatArray  # [n, 2]
    model_error: ModelErrorReport   # which targets' readings leave the model


@dataclass
class _Tracks:
    """Per-track arrays, in lane order (nearest to the conflict point first)."""

    ids: NDArray[np.int64]          # [n]
    x: FloatArray                   # [n, 2, G, 2] (d, v) estimate under each hypothesis (b, g)
    cov: FloatArray                 # [n, 2, G, 2, 2]
    v0: FloatArray                  # [n, G] desired-speed hypotheses
    w: FloatArray                   # [n, 2, G] joint posterior over (b, v0)
    support: NDArray[np.bool_]      # [n, 2] consistency filter's sets (update = consistency)
    p_outside: FloatArray           # [n] p(v0 outside the spawn range | first reading)
    cusum: FloatArray               # [n] CUSUM of the innovations' model-error evidence
    score: FloatArray               # [n] model-error score now (> 0: flagged)
    unexplained: NDArray[np.bool_]  # [n] flagged by either model-error test (latched)
    unpredicted: NDArray[np.bool_]  # [n] flagged by the motion test (latched)

    def take(self, index: NDArray[np.int64]) -> _Tracks:
        return _Tracks(self.ids[index], self.x[index], self.cov[index], self.v0[index],
                       self.w[index], self.support[index], self.p_outside[index],
                       self.cusum[index], self.score[index], self.unexplained[index],
                       self.unpredicted[index])

    def moments(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The mixture's (d, v) [n, 2]; (d, v) given each behaviour [n, 2, 2] (track, b,
        component); and the variances within a behaviour averaged over the belief [n, 2]: what
        is uncertain once b is sampled (b itself the planner samples)."""
        n = self.ids.size
        mean, by_b, var = np.empty((n, 2)), np.empty((n, 2, 2)), np.empty((n, 2))
        summarize_tracks(self.x, self.cov, self.w, mean, by_b, var)
        return mean, by_b, var


class SceneEstimator:
    """Belief and hidden-state estimate over an episode: ``reset`` at its start, then
    ``update`` with each perceived scene."""

    def __init__(self, sim: Simulator, update: str | None = None,
                 privileged: bool = False) -> None:
        cfg = sim.scenario.belief
        self.sim = sim
        self.privileged = privileged
        self.update_rule = ("consistency" if privileged else cfg.update) if update is None \
            else update
        if self.update_rule not in ("likelihood", "consistency"):
            raise ValueError(f"belief update must be 'likelihood' or 'consistency', got "
                             f"{self.update_rule!r}")
        self.eps_v = cfg.speed_tolerance_mps
        self.q_var = np.array([cfg.model_position_std_m ** 2, cfg.model_speed_std_mps ** 2])
        self.log_kappa = float(np.log(cfg.max_likelihood_ratio))
        self.threshold = cfg.support_threshold if self.update_rule == "likelihood" else 0.0
        self.g = 1 if privileged else cfg.desired_speed_hypotheses
        t = sim.scenario.targets
        self.v0_min, self.v0_max = t.desired_speed_min_mps, t.desired_speed_max_mps
        # The desired-speed prior: the spawn range, and (mass eps) a wider range around it.
        self.v0_wide_min = max(self.v0_min - cfg.desired_speed_prior_margin_mps, V0_FLOOR)
        self.v0_wide_max = self.v0_max + cfg.desired_speed_prior_margin_mps
        self.v0_outside = cfg.desired_speed_outside_prior
        self.error_inflation = cfg.model_error_inflation
        self.error_threshold = cfg.model_error_threshold
        self.dt = sim.scenario.timing.decision_dt_s
        self.noise_n0 = cfg.noise_prior_readings
        self._tracks: _Tracks | None = None
        self._previous: PerceivedScene | None = None
        self._noise_sum = np.zeros(2)
        self._noise_count = np.zeros(2)

    def reset(self) -> None:
        self._tracks = None
        self._previous = None
        self._noise_sum = np.zeros(2)
        self._noise_count = np.zeros(2)

    # ------------------------------------------------------------------------- priors
    def _new_tracks(self, scene: PerceivedScene, index: NDArray[np.int64],
                    truth: SimState | None) -> _Tracks:
        """Tracks of targets seen for the first time. A target read at decision 0 has just
        spawned cruising at its desired speed, so under hypothesis v0_g its speed *is* v0_g:
        its hypotheses are the quantile mid-points of the posterior given that reading
        (``_spawn_hypotheses``; an exact reading is every hypothesis). A target first seen
        later starts from the quantile mid-points of the scenario's uniform prior."""
        n, g = index.size, self.g
        ids = scene.target_id[index]
        d, v = scene.target_d_m[index], scene.target_v_mps[index]
        d_var, v_var = scene.target_d_var_m2[index], scene.target_v_var_m2ps2[index]
        lo, hi = self.v0_min, self.v0_max
        grid = lo + (np.arange(g) + 0.5) / g * (hi - lo)                            # [G]
        at_spawn = scene.decision == 0
        p_out = np.zeros(n)
        if truth is not None:
            v0 = truth.target_desired_v_mps[0, ids][:, None].copy()
        elif at_spawn:
            v0, p_out = self._spawn_hypotheses(v, v_var)
        else:
            v0 = np.broadcast_to(grid[None, :], (n, g)).copy()
        x = np.empty((n, 2, g, 2))
        x[..., 0] = d[:, None, None]
        x[..., 1] = v[:, None, None]
        cov = np.zeros((n, 2, g, 2, 2))
        cov[..., 0, 0] = d_var[:, None, None]
        cov[..., 1, 1] = v_var[:, None, None]
        w = np.full((n, 2, g), 0.5 / g)
        if at_spawn and truth is None:
            # Under hypothesis v0_g a target just spawned cruises at v0_g: its speed is v0_g.
            noisy = v_var > 0.0
            x[noisy, :, :, 1] = v0[noisy][:, None, :]
            cov[noisy, :, :, 1, 1] = 0.0
        cusum = np.zeros(n)
        score = model_error.scores(p_out, cusum, self.error_threshold)
        return _Tracks(ids.copy(), x, cov, v0, w, np.ones((n, 2), dtype=bool), p_out, cusum,
                       score, score > 0.0, np.zeros(n, dtype=bool))

    def _spawn_hypotheses(self, v: FloatArray, v_var: FloatArray,
                          ) -> tuple[FloatArray, FloatArray]:
        """[n, G] desired-speed hypotheses of targets first read at decision 0: the quantile
        mid-points of the posterior p(v0 | v_obs) ~ p(v0) N(v_obs; v0, sigma_v^2), with the
        prior p(v0) = (1 - eps) U[spawn range] + eps U[wide range] (equally weighted). An
        exact reading is its own desired speed, wherever it lies in the wide range. Also
        each target's posterior mass on the wide component, p_out (``model_error``)."""
        g = self.g
        lo_w, hi_w = self.v0_wide_min, self.v0_wide_max
        v0 = np.repeat(np.clip(v, lo_w, hi_w)[:, None], g, axis=1)
        p_out = ((v < self.v0_min) | (v > self.v0_max)).astype(np.float64)
        noisy = v_var > 0.0
        if not noisy.any():
            return v0, p_out
        u = np.linspace(lo_w, hi_w, _PRIOR_GRID)                                    # [K]
        step = u[1] - u[0]
        inside = (u >= self.v0_min - 0.5 * step) & (u <= self.v0_max + 0.5 * step)
        if not inside.any():                                    # pragma: no cover
            inside[np.argmin(np.abs(u - self.v0_min))] = True
        outside = np.full(u.size, self.v0_outside / u.size)
        prior = (1.0 - self.v0_outside) * inside / inside.sum() + outside           # [K]
        err = (v[noisy, None] - u[None, :]) ** 2 / v_var[noisy, None]               # [k, K]
        like = np.exp(-0.5 * (err - err.min(axis=1, keepdims=True)))
        post = prior[None, :] * like
        cdf = np.cumsum(post, axis=1)
        total = cdf[:, -1:]
        p_out[noisy] = (like @ outside) / total[:, 0]
        cdf /= total
        q = (np.arange(g) + 0.5) / g
        v0[noisy] = np.array([np.interp(q, c, u) for c in cdf])
        return v0, p_out

    # ------------------------------------------------------------------------- update
    def applied_action(self, scene: PerceivedScene) -> int:
        """The action index nearest to the acceleration the scene says was applied."""
        accels = self.sim.accelerations_mps2
        return int(np.argmin(np.abs(accels - scene.applied_accel_mps2)))

    def update(self, scene: PerceivedScene, truth: SimState | None = None) -> SceneEstimate:
        """Fold in the newest scene (the previous one, one decision earlier, and the
        acceleration applied since, which the scene carries, drive the prediction). A scene of
        another episode, or at decision 0, starts afresh. ``truth`` is read only by the
        privileged ablation."""
        if self.privileged:
            if truth is None or truth.batch_size != 1:
                raise ValueError("the privileged estimator needs the true state (batch of 1)")
            scene = _complete_with_truth(scene, truth)
        else:
            truth = None
        prev, tracks = self._previous, self._tracks
        restart = (prev is None or tracks is None or scene.decision == 0
                   or scene.episode != prev.episode or scene.decision != prev.decision + 1)
        if restart:
            self._noise_sum[:] = 0.0
            self._noise_count[:] = 0.0
            tracks = self._new_tracks(scene, np.arange(scene.target_count), truth)
        else:
            assert prev is not None and tracks is not None
            tracks = self._advance(prev, tracks, scene, self.applied_action(scene), truth)
        mean, by_b, var = tracks.moments()
        order = np.argsort(mean[:, 0], kind="stable")
        tracks = tracks.take(order)
        self._tracks, self._previous = tracks, scene
        return self._estimate(scene, tracks, mean[order], by_b[order], var[order])

    def _model_state(self, ego_s: float, ego_v: float, decision: int, x: FloatArray,
                     v0: FloatArray) -> SimState:
        n = x.shape[0]
        return SimState(
            ego_s_m=np.array([ego_s]), ego_v_mps=np.array([ego_v]),
            target_d_m=x[None, :, 0].copy(), target_v_mps=x[None, :, 1].copy(),
            target_desired_v_mps=v0[None, :].copy(), behaviour=np.zeros((1, n), dtype=np.int8),
            decision_index=np.array([decision], dtype=np.int64), score=np.zeros(1))

    def _advance(self, prev: PerceivedScene, tracks: _Tracks, scene: PerceivedScene,
                 action: int, truth: SimState | None) -> _Tracks:
        # Match this scene's targets to the tracks by id; unmatched ones start new tracks.
        where = {int(t): k for k, t in enumerate(tracks.ids.tolist())}
        matched = np.array([where.get(int(t), -1) for t in scene.target_id.tolist()],
                           dtype=np.int64)
        old = matched >= 0
        k_old = matched[old]
        n = tracks.ids.size
        z_all = np.full((n, 2), np.nan)
        z_var = np.zeros((n, 2))
        z_all[k_old, 0], z_all[k_old, 1] = scene.target_d_m[old], scene.target_v_mps[old]
        z_var[k_old, 0] = scene.target_d_var_m2[old]
        z_var[k_old, 1] = scene.target_v_var_m2ps2[old]
        stated = z_var.copy()
        z_var *= self.noise_scale[None, :]
        pred = np.empty((n, 2, self.g, 2))
        if n:
            sim = self.sim
            predict_hypotheses(
                prev.ego_s_m, prev.ego_v_mps, float(sim.accelerations_mps2[action]), tracks.x,
                np.ascontiguousarray(np.diagonal(tracks.cov, axis1=3, axis2=4)), tracks.v0,
                tracks.w, z_all, z_var, self.q_var, sim.table.d_lo_m, sim.table.d_hi_m,
                sim.step_params, pred)
        x_h = np.ascontiguousarray(pred[k_old])                                     # [m,2,G,2]
        z = np.ascontiguousarray(z_all[k_old])
        r = np.ascontiguousarray(z_var[k_old])
        w = np.ascontiguousarray(tracks.w[k_old])
        x_new = np.empty((k_old.size, 2, self.g, 2))
        p_new = np.empty((k_old.size, 2, self.g, 2, 2))
        innov = np.empty((k_old.size, 5))
        update_tracks(x_h, z, r, np.ascontiguousarray(tracks.cov[k_old]), w, self.dt,
                      self.q_var, self.log_kappa, P_FLOOR, self.privileged, x_new, p_new, innov)
        nis = innov[:, 0]
        self._learn_noise(innov, np.ascontiguousarray(stated[k_old]))
        support = tracks.support[k_old].copy()
        if self.update_rule == "consistency":
            support = self._consistent(support, x_h, z)
        p_out = tracks.p_outside[k_old]
        cusum = model_error.cusum(tracks.cusum[k_old],
                                  model_error.innovation_llr(nis, self.error_inflation))
        score = model_error.scores(p_out, cusum, self.error_threshold)
        flagged = tracks.unexplained[k_old] | (score > 0.0)
        unpredicted = tracks.unpredicted[k_old] | (cusum > self.error_threshold)
        carried = _Tracks(tracks.ids[k_old], x_new, p_new, tracks.v0[k_old], w, support,
                          p_out, cusum, score, flagged, unpredicted)
        if old.all():
            return carried
        return _concat(carried, self._new_tracks(scene, np.flatnonzero(~old), truth))

    @property
    def noise_scale(self) -> FloatArray:
        """[2] the factors (d, v) by which the readings' variances are taken to exceed what
        the sensor states: alpha_c = max(1, (n0 + sum (e_c^2 - A_c) / R_c) / (n0 + n)) over
        the episode's n readings so far with R_c > 0 (covariance matching on the innovations
        e of each track's best hypothesis, A its predicted variance; n0 =
        ``belief.noise_prior_readings``). 1 until readings say otherwise, and always with
        exact readings."""
        if self.privileged:
            return np.ones(2)
        return np.maximum(1.0, (self.noise_n0 + self._noise_sum)
                          / (self.noise_n0 + self._noise_count))

    def _learn_noise(self, innov: FloatArray, stated: FloatArray) -> None:
        if not stated.any():
            return
        for c in range(2):
            has = stated[:, c] > 0.0
            if has.any():
                e, a = innov[has, 1 + c], innov[has, 3 + c]
                self._noise_sum[c] += float(np.sum((e * e - a) / stated[has, c]))
                self._noise_count[c] += int(has.sum())

    def _consistent(self, support: NDArray[np.bool_], x_h: FloatArray,
                    z: FloatArray) -> NDArray[np.bool_]:
        """The paper's filter: keep behaviour b while some hypothesis of it predicts the
        perceived speed within epsilon_v; never empty (what fits now, else the closest)."""
        err = np.abs(x_h[..., 1] - z[:, None, None, 1]).min(axis=2)                 # [m, 2]
        fits = err < self.eps_v
        kept = support & fits
        empty = ~kept.any(axis=1)
        kept[empty] = fits[empty]
        still = ~kept.any(axis=1)
        closest = np.zeros_like(kept)
        closest[np.arange(kept.shape[0]), np.argmin(err, axis=1)] = True
        kept[still] = closest[still]
        return kept

    def _estimate(self, scene: PerceivedScene, tracks: _Tracks, x: FloatArray,
                  by_b: FloatArray, var: FloatArray) -> SceneEstimate:
        p_b = tracks.w.sum(axis=2)
        # As an offset from the first hypothesis: exact when a track's hypotheses are all one
        # value (an exact first reading), whatever the weights' round-off.
        v0_mean = tracks.v0[:, 0] + np.einsum("nbg,ng->n", tracks.w,
                                              tracks.v0 - tracks.v0[:, :1])
        if self.update_rule == "consistency":
            belief = Belief.from_support(tracks.support)
        else:
            belief = Belief(p_b, self.threshold)
        state = self._model_state(scene.ego_s_m, scene.ego_v_mps, scene.decision, x, v0_mean)
        std = np.sqrt(np.maximum(var, 0.0))
        report = ModelErrorReport(tracks.score.copy(), tracks.unexplained.copy(),
                                  tracks.unpredicted.copy())
        return SceneEstimate(state, belief, tracks.ids.copy(), std[:, 0].copy(),
                             std[:, 1].copy(), by_b[:, :, 0].copy(), by_b[:, :, 1].copy(),
                             report)


def _concat(a: _Tracks, b: _Tracks) -> _Tracks:
    return _Tracks(*(np.concatenate([getattr(a, f.name), getattr(b, f.name)])
                     for f in dataclasses.fields(_Tracks)))


def _complete_with_truth(scene: PerceivedScene, truth: SimState) -> PerceivedScene:
    """Every target of the true scene: the perceived readings where there are some, the true
    (d, v) of those out of range."""
    n = truth.target_count
    d = truth.target_d_m[0].copy()
    v = truth.target_v_mps[0].copy()
    d[scene.target_id] = scene.target_d_m
    v[scene.target_id] = scene.target_v_mps
    d_var = np.zeros(n)
    v_var = np.zeros(n)
    d_var[scene.target_id] = scene.target_d_var_m2
    v_var[scene.target_id] = scene.target_v_var_m2ps2
    return PerceivedScene(scene.episode, scene.decision, scene.ego_s_m, scene.ego_v_mps,
                          scene.applied_accel_mps2, np.arange(n, dtype=np.int64), d, v,
                          d_var, v_var)

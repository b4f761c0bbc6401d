# The unprotected left turn (paper §5.1-5.2). Every number of the scenario lives here, with its
# unit in its name. docs/scenario.md explains each value. Coordinates: x east, y north, the
# intersection centred on the origin, right-hand traffic.
scenario_version: 1

geometry:
  lane_width_m: 4.0          # one lane per direction on both roads
  turn_radius_m: 10.0        # radius of the ego's left-turn arc (path of the vehicle centre)
  approach_length_m: 20.0    # straight path from the ego's start to the start of the arc
  exit_length_m: 4.0         # straight path after the arc; reaching its end = success

vehicles:
  length_m: 5.0
  width_m: 2.0

ego:
  initial_speed_mps: 6.0
  max_speed_mps: 9.0
  accelerations_mps2: [-4.0, -2.0, -1.0, 0.0, 1.0, 2.0]   # the discrete action set A

targets:
  count: 8                               # N oncoming vehicles, one behaviour b_i each
  desired_speed_min_mps: 8.0
  desired_speed_max_mps: 10.0
  first_distance_min_m: -5.0             # first target's distance to the conflict point at t=0
  first_distance_max_m: 25.0
  time_headway_min_s: 1.5                # spacing of the stream, follower's desired speed x headway
  time_headway_max_s: 5.0
  idm:                                   # car-following among targets (Treiber's IDM)
    max_acceleration_mps2: 1.5
    comfortable_deceleration_mps2: 3.0
    max_deceleration_mps2: 9.0
    time_headway_s: 1.0
    minimum_gap_m: 2.0
    acceleration_exponent: 4.0
  cooperative:                           # b_i = 0; aggressive (b_i = 1) ignores the ego entirely
    ego_trigger_distance_m: 30.0         # yields while the ego is this close to the conflict point (its whole approach)
    ego_min_speed_mps: 5.0               # ... and moving at least this fast (an ego that slows down is giving way)
    yield_range_m: 60.0                  # ... and the target is closer than this to it
    commit_distance_m: 6.0               # ... until it is this close to it: too close to stop, it drives on
    yield_speed_mps: 2.0                 # slows to this, never lower: it never stops
    yield_deceleration_mps2: 4.0         # braking once it sees the ego turning

traffic:                                 # evaluation episodes (training: every target aggressive)
  p_aggressive: 0.5                      # each b_i aggressive with this probability

timing:
  physics_dt_s: 0.1
  decision_dt_s: 0.5
  max_decisions: 60                      # episode limit: 30 s

reward:
  collision: -5.0
  step: -0.1

observation:
  targets_observed: 4                    # the K nearest targets not yet past the conflict zone
  ego_progress_scale_m: 20.0
  speed_scale_mps: 10.0
  target_distance_scale_m: 30.0
  absent_target_distance_m: 100.0        # how an empty slot is filled

perception:                              # what the ego's sensors report of each target (only)
  position_noise_std_m: 0.0              # Gaussian noise on its distance along its lane (0 = exact)
  speed_noise_std_mps: 0.0               # Gaussian noise on its speed (0 = exact)
  sensing_range_m: null                  # targets farther from the ego are not reported (null = no limit)
  reported_position_noise_std_m: null    # the noise the reports state (their variances); null = the true noise
  reported_speed_noise_std_mps: null     # ... a sensor noisier than it says has these below the true values
  occluders: []                          # static obstacles to the line of sight: [{name, polygon_m: [[x, y], ..., first]}]

belief:                                  # p(b_i | tau) and the estimate of what is not perceived
  update: likelihood                     # likelihood: Bayes with the sensor model; consistency: the paper's epsilon_v filter
  speed_tolerance_mps: 0.5               # epsilon_v of appendix A.4 (update: consistency only)
  model_position_std_m: 0.05             # error of the one-decision prediction of a target's position
  model_speed_std_mps: 0.1               # ... and of its speed, beyond the sensor noise
  max_likelihood_ratio: 50.0             # one reading changes a behaviour's odds by at most this factor
  support_threshold: 0.01                # a behaviour below this probability is not rolled out
  desired_speed_hypotheses: 9            # desired-speed values per target in the estimator
  desired_speed_prior_margin_mps: 5.0    # the desired-speed prior reaches this far beyond the spawn range ...
  desired_speed_outside_prior: 0.05      # ... with this much of its mass (drivers outside the model's range)
  model_error_inflation: 10.0            # model-error test: innovations this many times larger than the model's ...
  model_error_threshold: 6.9             # ... once their CUSUM log-likelihood ratio exceeds this (log 1000)
  noise_prior_readings: 20.0             # the stated sensor noise counts as this many readings when the innovations re-estimate it

planner:
  samples: 200                           # M
  horizon_decisions: 20                  # rollouts end at episode end or after 10 s
  break_ties_by_progress: true           # equally safe policies: the one that clears the zone
                                         # soonest (false: the first, pi*, as Algorithm 2 reads)
  uncertainty_margin_sigmas: 2.0         # rollouts widen collision intervals by this many sigma
                                         # of the estimate's position error (0: none)
  unexplained_min_probability: 0.1       # a target whose motion the model cannot explain keeps both behaviours, each at least this likely
  unexplained_margin_m: 0.0              # ... and its collision interval widens by this much
  unexplained_gap_keeping: true          # ... and the rollouts also let every target keep its gap (brake only inside IDM's desired gap); the worse estimate counts

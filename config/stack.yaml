# Parameters of every node of the stack, in the ROS 2 params-file format. The stack is the
# recommended controller (docs/results.md): H-control + init. over pi* (models/pi_star), pi1 + init.
# (models/pi1_rbinit) and pi2 + init. (models/pi2_rbinit). config/paper_pair.yaml is the same
# stack with the paper's pair (pi*, pi1 + init.). Used by
# `contingency-stack` (which starts one policy_node per section holding a `checkpoint`) and by
# launch/contingency.launch.py. Later entries win: the node sections override `/**`.
# docs/runtime.md describes each parameter.
/**:
  ros__parameters:
    use_sim_time: true          # every node follows the sim's /clock
    scenario: ""                # scenario YAML; empty = the packaged left turn

sim_node:
  ros__parameters:
    use_sim_time: false         # the sim is the clock: it stamps from its own simulated time
    mode: lockstep              # lockstep | realtime
    seed: 0                     # run seed S: episode k = episode_initial_state(sim, S, k)
    episodes: 0                 # 0 = forever
    world: packaged             # packaged (the project's simulator) | sumo (Eclipse SUMO)
    world_scenario: ""          # the world's scenario YAML; "" = the scenario above (the model's)
                                # world_overrides: ["FIELD=VALUE", ...] world-only changes
    p_aggressive: -1.0          # each target's behaviour; < 0 = world scenario's traffic.p_aggressive
    command_timeout_s: 1.0      # wall s without a command before the sim's fallback applies
    realtime_rate_hz: 0.0       # 0 = 1 / decision_dt_s (2 Hz): sim time at wall speed
    marker_period_s: 0.2        # wall s between /sim/markers
    clock_max_rate_hz: 50.0     # most /clock per wall second (lockstep runs far faster)
    autostart: true             # start once the planner lists min_usable_policies usable
                                # policies; false: wait for /sim/start (std_srvs/Trigger)
    min_usable_policies: 3      # = the policy sections below (pi_star, pi1_rbinit,
                                # pi2_rbinit)
    wait_for_recorder: ""       # recorder node to wait for before the first episode (its
                                # subscriptions to every per-decision topic); "" = none.
                                # contingency-stack --bags and the launch file's record:=true
                                # set it to recorder_node

policy_pi_star:
  ros__parameters:
    policy_name: pi_star
    role: optimal
    checkpoint: models/pi_star

policy_pi1_rbinit:
  ros__parameters:
    policy_name: pi1_rbinit
    role: contingency
    checkpoint: models/pi1_rbinit

policy_pi2_rbinit:
  ros__parameters:
    policy_name: pi2_rbinit
    role: contingency
    checkpoint: models/pi2_rbinit

planner_node:
  ros__parameters:
    action_deadline_s: 0.05     # wall s to wait for the chosen policy node's action
    graph_poll_period_s: 0.25   # wall s between looks for policies arriving or leaving
    samples: 0                  # M; 0 = the scenario's planner.samples (200)
    seed: 0                     # the planner's own sampling seed (contingency-stack: --seed)
    policies:                   # the only policies that may drive: "name:role[:sha256prefix]"
                                # (the policy sections above); a listed policy declaring
                                # another role or weights is refused, an unlisted one ignored
      - "pi_star:optimal"
      - "pi1_rbinit:contingency"
      - "pi2_rbinit:contingency"
    allow_unlisted_policies: false   # true: experiments with policies not listed

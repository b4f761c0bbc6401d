# One decision of the hierarchical contingency planner, published on /planner/decision after
# /planner/command: the policies it planned over with their estimates, the one it chose, where
# the commanded action came from, the belief over the targets' behaviours and the timings.

string SOURCE_POLICY_NODE = "policy_node"  # the chosen policy node's served action was used
string SOURCE_MIRROR = "mirror"            # the planner's mirror of the chosen policy computed it
string SOURCE_FALLBACK = "fallback"        # no usable policy: the safe fallback drove
string CHOSEN_FALLBACK = "fallback"        # the value of chosen when the fallback drove

std_msgs/Header header             # stamp: the scene's (sim) stamp; frame_id: the label e<episode>/d<decision>
uint32 episode                     # episode index k of the scene it answers
uint32 decision                    # decision index j within the episode
uint32 planner_seed                # the planner's seed parameter (episode k samples planner_rng(seed, k))
PolicyEstimate[] policies          # the usable policies it planned over, in planning order (empty: fallback)
string chosen                      # name of the chosen policy, or CHOSEN_FALLBACK
string source                      # SOURCE_POLICY_NODE, SOURCE_MIRROR or SOURCE_FALLBACK
string reason                      # why the source is not the policy node ("" when it is)
uint8 action                       # commanded action: index into the scenario's action set
float64 accel_mps2                 # commanded acceleration [m/s^2] (the action's)
int16 served_action                # action index the chosen node served (-1: none arrived in time)
TargetBelief[] targets             # the belief: each track of the planner's estimate, in lane order, with its p(aggressive)
uint32 configurations              # behaviour configurations mu rolled out
bool enumerated                    # true: every configuration enumerated; false: M sampled
uint32 rollout_decisions           # decisions each rollout simulated
float64 compute_time_ms            # wall time of the rollouts [ms]
float64 act_ms                     # wall time of estimate, belief update and rollouts [ms]
float64 latency_ms                 # wall time from the scene's arrival to the command sent [ms]
bool observation_checked           # whether the observation on the wire had arrived to be compared
bool observation_consistent        # (if checked) it equals the one the scene implies
float64 fallback_collision_rate    # the fallback's estimated collision rate (fallback only; NaN otherwise)
bool model_error                   # some target's readings leave the planner's model (planned for conservatively: docs/planner.md)
float64 model_error_score          # the largest target's model-error score (> 0: flagged)

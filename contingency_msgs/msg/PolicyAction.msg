# A policy node's answer to one observation, on /policy/<name>/action: the Q-values of every
# action, the greedy one, the decision it answers and the weights (and process) that computed it.

std_msgs/Header header             # stamp: the node's (sim) time when it computed it; frame_id: the label e<episode>/d<decision>
uint32 episode                     # episode index k of the observation it answers
uint32 decision                    # decision index j of that observation
uint8 action                       # greedy action: index into the scenario's action set (argmax of q_values)
float64 accel_mps2                 # that action's acceleration [m/s^2]
float32[] q_values                 # Q-value of each action of the action set, in its order
string weights_sha256              # SHA-256 (hex) of the weights that computed it
string instance                    # id of the serving process, drawn once per process (see PolicyDescription)

# The simulator's true scene at one decision, hidden from the planner: the configuration mu of
# behaviours, the desired speeds and the exact states. Published latched on /sim/ground_truth
# for the recorder and the evaluation; the planner never subscribes to it.

std_msgs/Header header             # stamp: sim time of the decision; frame_id: the map frame
uint32 episode                     # episode index k of the run
uint32 decision                    # decision index j within the episode
uint32 seed                        # run seed of the simulator
float64 ego_progress_m             # ego's arc length along its path
float64 ego_speed_mps              # ego's speed
TargetTruth[] targets              # every target, front to back along its lane

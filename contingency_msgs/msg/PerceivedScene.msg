# What the planner may know at one decision: the ego's own state and the targets it perceives
# (those within its sensing range), with their measurement noise. Published by sim_node on
# /sim/scene; any perception stack can publish it instead.

std_msgs/Header header             # stamp: (sim) time of the decision; frame_id: the map frame
uint32 episode                     # episode index k of the run
uint32 decision                    # decision index j within the episode (0 at its start)
float64 ego_progress_m             # ego's arc length along its left-turn path
float64 ego_speed_mps              # ego's speed
float64 ego_applied_accel_mps2     # acceleration applied over the step that led here (0 at j = 0)
PerceivedTarget[] targets          # perceived targets, nearest to the conflict point first

# The start or end of an episode, latched on /sim/episode (never mu: that is on
# /sim/ground_truth). Fields marked "end" are 0 or empty in a start event.

string EVENT_START = "start"
string EVENT_END = "end"
string OUTCOME_SUCCESS = "success"
string OUTCOME_COLLISION = "collision"
string OUTCOME_TIMEOUT = "timeout"

std_msgs/Header header             # stamp: sim time of the event; frame_id: the map frame
uint32 episode                     # episode index k of the run
string event                       # EVENT_START or EVENT_END
uint32 seed                        # the sim's run seed S
string mode                        # the sim's mode: lockstep or realtime
float64 sim_time_s                 # sim time of the event [s]
string outcome                     # end: OUTCOME_SUCCESS, OUTCOME_COLLISION or OUTCOME_TIMEOUT
uint32 steps                       # end: decisions the episode took
float64 score                      # end: the episode's score
uint32 late_commands               # end: realtime ticks whose command came late (previous one held)
uint32 fallback_decisions          # end: decisions the sim's safe fallback drove

# The planner's belief about one tracked target: an element of PlannerDecision.targets.

uint32 id                          # track id of the estimate (the PerceivedTarget's id)
float64 p_aggressive               # p(behaviour = aggressive | observations so far), in [0, 1]

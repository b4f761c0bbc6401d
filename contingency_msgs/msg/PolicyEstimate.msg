# One policy as a planner decision planned with it: which weights, and what its rollouts
# estimated. An element of PlannerDecision.policies, in planning order.

string name                        # the policy's name (its topics are /policy/<name>/...)
string role                        # optimal (pi*), contingency (pi1) or other
string weights_sha256              # SHA-256 (hex) of the mirrored weights the rollouts used
string instance                    # id of the process whose description named them ("" = none given)
float64 collision_rate             # estimated collision rate of its rollouts, in [0, 1]
float64 clear_decisions            # expected decisions until the ego clears the conflict zone
float64 clear_time_s               # the same in seconds: clear_decisions * decision_dt_s

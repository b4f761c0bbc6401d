# One policy as the planner sees it: an element of PlannerPolicies.policies.

string STATE_USABLE = "usable"
string STATE_NOT_ALIVE = "not_alive"
string STATE_WAITING_FOR_WEIGHTS = "waiting_for_weights"
string STATE_REFUSED = "refused"
string STATE_NO_DESCRIPTION = "no_description"

string name                        # policy name
string role                        # role from its description ("" until one arrived)
string weights_sha256              # digest its confirmed description names ("" = none)
string instance                    # serving process of that description ("" = none)
string state                       # one of the STATE_* values (or another state the planner names)
bool alive                         # its action publisher is alive (liveliness, or recent actions)
string reason                      # why it is not usable, when there is more to say than state ("" = nothing)
uint32 resets                      # times its description stopped being trusted (another process may serve)
float64 advertised_wall_s          # its description's since_wall_s (Unix seconds; NaN = none)

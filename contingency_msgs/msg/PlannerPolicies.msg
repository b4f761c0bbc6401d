# The planner's view of the policies, latched on /planner/policies and published whenever it
# changes. The sim starts its episodes once enough policies are usable.

float64 wall_time_s                # wall time (Unix seconds) of this listing
string[] usable                    # names of the usable policies, in planning order
PolicyStatus[] policies            # every policy the planner knows of, by name

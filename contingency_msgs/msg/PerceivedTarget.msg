# One oncoming target as the ego's sensors report it: where it is along its lane and how fast
# it goes, each with the variance of its measurement noise. Nothing else: a target's behaviour,
# desired speed or driver-model state is never perceived (see GroundTruth).

uint32 id                          # track id, stable over an episode
float64 distance_m                 # distance along its lane before the conflict point (negative: past it)
float64 speed_mps                  # speed along its lane
float64 distance_variance_m2       # variance of distance_m's measurement noise (0: exact)
float64 speed_variance_m2ps2       # variance of speed_mps's measurement noise (0: exact)

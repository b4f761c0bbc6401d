# One target's true state and hidden driver model: for recording and evaluation only.

uint8 COOPERATIVE = 0
uint8 AGGRESSIVE = 1

uint32 id                          # same id as its PerceivedTarget
uint8 behaviour                    # COOPERATIVE or AGGRESSIVE (b_i, never observable)
float64 desired_speed_mps          # the IDM desired (cruise) speed
float64 distance_m                 # true distance before the conflict point (negative: past it)
float64 speed_mps                  # true speed
bool perceived                     # whether the ego's sensors report it at this decision

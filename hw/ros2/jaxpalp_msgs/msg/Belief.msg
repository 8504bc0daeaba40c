# The belief after one sweep (Eq. 3), its Eq. 5 estimate and the information gain (Eq. 4).
std_msgs/Header header           # stamp: the sweep record's; frame_id: "stage"
uint32 sequence                  # the sweep it follows
float64 p_nodule                 # P(N)
float64[] depths_mm              # the depth grid D (mm)
float64[] p_depth                # P(d) on D
float64 max_p_depth              # max_d P(d)
float64 depth_mm                 # sum_d P(d) d (Eq. 5, mm)
float64[2] interval_mm           # central 90 % credible interval of d (mm)
float64 info_gain_nats           # KL(posterior || prior) (Eq. 4, nats)
bool valid                       # the observation was used
bool continues                   # Algorithm 1 goes on after this sweep
float64 compute_s                # controller step time (s); NaN: not logged
string record_json

# The final estimate of a session. NaN marks a number the record does not hold.
std_msgs/Header header
string status                    # completed / aborted / ...
bool detected
float64 p_nodule
float64 max_p_depth
float64 depth_mm                 # Eq. 5 estimate (mm)
float64 x_mm                     # nodule position estimate (mm)
float64 y_mm
uint32 sweeps
string record_json

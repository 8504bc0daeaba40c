# A rig's state and health (hw.rig.RigStatus). NaN marks a number not known yet.
string state                     # idle / sweeping / aborted / fault / closed
bool healthy
float64 stiffness_nm_per_rad
float64[2] position_mm
float64 zero_mm
uint32 sweeps
string last_abort                # empty: none
string detail

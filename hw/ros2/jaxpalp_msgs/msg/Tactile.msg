# One tactile frame (20 Hz) of the probe's skin.
std_msgs/Header header           # frame_id: "probe"
uint32 sequence                  # the sweep
float64[] taxels                 # raw taxel pressures; NaN: missing
float64[] taxel_x_mm             # each taxel's offset from the reported point (mm)
float64[] taxel_y_mm

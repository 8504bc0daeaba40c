# One indentation sample (10 kHz, with the force's WrenchStamped of the same stamp).
std_msgs/Header header           # frame_id: "probe"
uint32 sequence                  # the sweep
float64 indentation_mm           # below the 0 mm contact height (mm); NaN: missing

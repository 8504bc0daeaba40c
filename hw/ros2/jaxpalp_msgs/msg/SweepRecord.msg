# One sweep record of the run log (a palpation or a calibration sweep).
# NaN marks a number the record does not hold.
std_msgs/Header header           # stamp: when it was logged; frame_id: "stage"
uint32 sequence
jaxpalp_msgs/SweepCommand command
float64[2] end_mm                # commanded end (x, y) of the reported point (mm)
float64 zero_mm                  # height of the detected 0 mm indentation (mm)
float64 prominence_n             # force peak prominence F (N), the controller's observation
float64 x_n_mm                   # nodule x from the tactile map at the peak (mm)
float64 y_n_mm                   # nodule y: probe y at the peak (mm)
float64 peak_width_mm            # peak's full width at half prominence (mm)
string recording_file            # sweeps/sweep_NNNN.nc in the log directory
string recording_sha256
string record_json               # the record verbatim (JSON, without its crc32)

# A whole sweep recording (jaxpalp.recording.SweepRecording), times on the rig's clock (s).
string direction
float64 stiffness_nm_per_rad
string metadata_json             # SweepRecording.metadata() (commanded start / length / speed /
                                 # indentation, tissue id, declared rates, full scale, extra)
float64[] force_time             # (s)
float64[] force                  # normal force (N); NaN: missing
bool has_indentation
float64[] indentation            # (mm), one per force sample when has_indentation
float64[] position_time          # (s)
float64[] x                      # reported point (mm)
float64[] y
bool has_tactile
float64[] tactile_time           # (s)
uint32 n_taxels
float64[] tactile                # frames x n_taxels, row-major
float64[] taxel_positions        # n_taxels x 2 (mm), row-major

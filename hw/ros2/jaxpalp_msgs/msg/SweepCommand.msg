# One commanded sweep (stage frame, mm). A lateral sweep moves the probe's reported point
# from start_mm along +y, a longitudinal one along -x.
uint32 sequence                 # index of the sweep in its session (0-based)
string direction                # "lateral" or "longitudinal"
float64 stiffness_nm_per_rad    # VLM joint stiffness (Nm/rad)
float64[2] start_mm             # start (x, y) of the reported point (mm)
float64 length_mm               # sweep length (mm)
float64 speed_mm_per_s          # sweep speed (mm/s)
float64 indentation_mm          # below the 0 mm contact height (mm)

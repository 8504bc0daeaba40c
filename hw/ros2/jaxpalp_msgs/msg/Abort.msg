# A refused or aborted sweep and its cause.
std_msgs/Header header
int64 sequence                   # -1: none
string cause                     # force / watchdog / rig / interrupted / ... (hw.safety)
string detail
string recording_file            # the partial recording; empty: none
string record_json

# A session resumed after a crash (with the limits it continued under, in record_json).
std_msgs/Header header
string record_json

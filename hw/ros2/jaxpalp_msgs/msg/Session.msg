# The run log's header (session.json), published once at the start of a log.
builtin_interfaces/Time stamp   # the header's created_unix_s
string schema                   # "jaxpalp.run_log"
uint32 schema_version
string kind                     # "session" (a palpation session) or "calibration"
string header_json              # the header verbatim (JSON)

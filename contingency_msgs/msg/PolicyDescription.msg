# What a policy node serves, latched on /policy/<name>/description: enough for a planner to
# mirror it from /policy/<name>/weights (std_msgs/UInt8MultiArray, the .safetensors bytes).

string ROLE_OPTIMAL = "optimal"            # pi*: planned first, wins ties
string ROLE_CONTINGENCY = "contingency"    # pi1
string ROLE_OTHER = "other"

string name                        # policy name: its topics are /policy/<name>/...
string role                        # ROLE_OPTIMAL, ROLE_CONTINGENCY or ROLE_OTHER
string checkpoint                  # path of the checkpoint it loaded (<path>.safetensors)
string weights_sha256              # SHA-256 (hex) of the weights bytes
uint64 weights_bytes               # size of the weights [bytes]
string metadata_json               # the checkpoint's metadata (its <path>.json), as a JSON object
string node                        # fully qualified name of the serving node
string instance                    # 16 hex digits drawn once per process: a restarted node has another
float64 since_wall_s               # wall time (Unix seconds) it began serving these weights

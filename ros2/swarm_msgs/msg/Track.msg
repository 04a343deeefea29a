# A tracked vehicle.
# Identity, stable while the track lives; never reused.
uint32 id
# The fleet member it is by that vehicle's own reports; 4294967295: known only by perception.
uint32 vehicle
# Map pose (covariance: x, y, yaw).
geometry_msgs/PoseWithCovariance pose
# Velocity in the map frame and yaw rate (covariance: vx, vy).
geometry_msgs/TwistWithCovariance twist
# Probability that the vehicle exists (the existence model's).
float64 existence
# Seconds since the track began.
float64 age
# True when front and back are told apart.
bool heading_resolved
# Scans in a row without a detection of it.
uint16 missed

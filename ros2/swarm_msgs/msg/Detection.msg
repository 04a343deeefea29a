# A verified vehicle.
# The tracker's track it updated or started; 0: not tracked.
uint32 track_id
# Pose in the map frame (covariance: x, y, yaw). Front and back look alike: the yaw is modulo pi
# unless heading_resolved.
geometry_msgs/PoseWithCovariance pose
# How well the occupancy grid and the beams support the vehicle, 0 to 1.
float32 identity
# True when the loaded outline matched best.
bool loaded
# True when front and back were told apart.
bool heading_resolved
# Vehicles whose scans saw it.
uint32[] contributors

# The ego's collision warning at one ego scan: its most severe track. Advisory only: the
# vehicle's safety laser scanner stays the safety function.
uint8 NONE=0
uint8 WARNING=1
uint8 PROTECTIVE=2
std_msgs/Header header
uint8 level
# The track judged most severe; 0: none.
uint32 track_id
# Seconds until the two outlines would touch at their velocities; negative: not within the horizon.
float64 time_to_collision
# When they come closest (s from the stamp), and how close (m; 0 when they touch).
float64 closest_approach_time
float64 closest_approach_distance
# Protective and warning field lengths ahead of the ego at its speed (m), and that speed (m/s).
float64 protective_length
float64 warning_length
float64 ego_speed

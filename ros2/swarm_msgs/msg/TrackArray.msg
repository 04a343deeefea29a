# The ego's tracks at one ego scan (frame "map").
std_msgs/Header header
Track[] tracks

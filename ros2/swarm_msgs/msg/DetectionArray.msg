# The verified vehicles of one ego scan.
# The ego scan's first beam, frame "map".
std_msgs/Header header
# The same instant in fleet time, with its error bound.
FleetStamp fleet_stamp
# Foreign scans fused into the occupancy grid.
uint32 merged_scans
Detection[] detections

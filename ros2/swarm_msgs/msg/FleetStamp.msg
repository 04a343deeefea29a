# Fleet time: nanoseconds since the Unix epoch, within error_bound_ns of the fleet's master.
int64 ns
# Error bound (ns); 9223372036854775807 (int64 max): not synchronised.
int64 error_bound_ns

#!/usr/bin/env python3
"""Example plug-in in Python: replays recorded scans (LMS111 JSON: `ranges`, `bearings`) as
`LaserScan`s of one vehicle's sensor at a fixed rate, stamped with the host clock.

    [[plugins]]
    name = "py-scanner"
    command = "plugins/python/file_scanner.py"   # executable; the supervisor passes the name
    vehicle = 7
    sensor = 0
    [plugins.config]
    files = ["tests/fixtures/real-scans/lms111-kam3k/laser_scan_1.json"]
    rate_hz = 25.0
    pose = [2.0, 3.0, 0.0]        # the vehicle's pose in the map (x, y, theta)
    error_bound_ms = 1.0
    phase_s = 0.0                 # scan instants: start_unix_ns + phase_s + k / rate_hz

The supervisor runs `command NAME ARGS…`, so the script itself is the command (with its
`#!/usr/bin/env python3` line); it sets `vehicle`,
`sensor` and `start_unix_ns` in the configuration, and stops it with SIGTERM.

Scans are due at `start_unix_ns + phase_s + k / rate_hz` on the host clock, the time base the
built-in simulated scanners share: the merge gate fuses a foreign scan only within 10 ms of an ego
scan, so a sensor on a free-running phase would be merged or not by the luck of its start.
"""

import json
import math
import signal
import sys
import time

from swarm_plugin import MAX_BEAMS, Plugin


def load(path):
    with open(path) as f:
        raw = json.load(f)
    ranges, bearings = raw["ranges"], raw["bearings"]
    if len(ranges) != len(bearings) or not 2 <= len(ranges) <= MAX_BEAMS:
        raise SystemExit(f"{path}: {len(ranges)} ranges, {len(bearings)} bearings (want equal, 2..{MAX_BEAMS})")
    return bearings[0], (bearings[-1] - bearings[0]) / (len(bearings) - 1), ranges


def main():
    name = sys.argv[1] if len(sys.argv) > 1 else "py-scanner"
    plugin = Plugin(name)
    cfg = plugin.config
    scans = [load(p) for p in cfg.get("files", [])]
    if not scans:
        raise SystemExit("config: `files` names no scan")
    period = 1.0 / float(cfg.get("rate_hz", 25.0))
    pose = cfg.get("pose", [0.0, 0.0, 0.0])
    bound_ns = int(float(cfg.get("error_bound_ms", 1.0)) * 1e6)
    period_ns = int(period * 1e9)
    origin_ns = int(cfg.get("start_unix_ns", time.time_ns())) + int(float(cfg.get("phase_s", 0.0)) * 1e9)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    # The first due instant from now on (the stage may start, or restart, late in the run).
    def next_due():
        return max(0, -(-(time.time_ns() - origin_ns) // period_ns))

    sequence = next_due()
    plugin.heartbeat(force=True)
    while not stop:
        angle_min, increment, ranges = scans[sequence % len(scans)]

        def fill(scan):
            h = scan.header
            h.vehicle_id, h.sensor_id, h.sequence = plugin.vehicle, plugin.sensor, sequence
            h.stamp.set(time.time_ns(), bound_ns)
            h.vehicle_pose.x, h.vehicle_pose.y, h.vehicle_pose.theta = pose
            scan.angle_min, scan.angle_increment = angle_min, increment
            scan.scan_time, scan.range_min, scan.range_max = period, 0.01, 30.0
            scan.ranges.len = len(ranges)
            for i, r in enumerate(ranges):
                scan.ranges.items[i] = r if math.isfinite(r) else float("inf")

        # Sleep until the scan is due, waking for heartbeats (a driver would block on its device
        # instead).
        due_ns = origin_ns + sequence * period_ns
        while not stop:
            plugin.heartbeat()
            now_ns = time.time_ns()
            if now_ns >= due_ns:
                break
            time.sleep(min(due_ns - now_ns, max(0, int((plugin.next_beat - time.monotonic()) * 1e9))) / 1e9)
        if stop:
            break
        plugin.publish_scan(fill)
        # A late wake skips the instants it missed rather than sending a burst.
        sequence = max(sequence + 1, next_due())
    plugin.heartbeat(force=True)


if __name__ == "__main__":
    main()

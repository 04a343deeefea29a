#!/usr/bin/env python3
"""Example plug-in in Python: a vehicle's own motion sources — wheel odometry on `v<id>/odom`
and, for a vehicle with its own localisation, its map pose on `v<id>/pose`. Here the wheels
are a constant twist integrated at `rate_hz`; a real plug-in reads its encoders (or its
localisation) in `read_twist` instead.

    [[plugins]]
    name = "py-motion"
    command = "plugins/python/motion_source.py"
    vehicle = 7
    sensor = 0
    [plugins.config]
    rate_hz = 50.0
    twist = [0.5, 0.0, 0.2]       # vx (m/s), vy (m/s), omega (rad/s) in the vehicle frame
    pose = [2.0, 3.0, 0.0]        # optional: the map pose where the odometry started; with it
                                  # the plug-in also publishes v<id>/pose (source external)
    error_bound_ms = 1.0

The localise stage localises on the odometry; without it (a vehicle with its own localisation)
the scanner stages stamp every scan from the published poses moved on by the odometry.
"""

import math
import signal
import sys
import time

from swarm_plugin import Plugin

# AMCL-style random error of an increment (as the simulated odometry's defaults,
# services/sim/src/odometry.rs): variance per metre and per radian.
ALPHA = (1e-4, 3e-6, 2.5e-5, 4e-6)


def read_twist(cfg):
    return [float(v) for v in cfg.get("twist", [0.0, 0.0, 0.0])]


def compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return [a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]]


def main():
    name = sys.argv[1] if len(sys.argv) > 1 else "py-motion"
    plugin = Plugin(name)
    cfg = plugin.config
    period = 1.0 / float(cfg.get("rate_hz", 50.0))
    bound_ns = int(float(cfg.get("error_bound_ms", 1.0)) * 1e6)
    origin = cfg.get("pose")
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    odom, sequence, last_ns = [0.0, 0.0, 0.0], 0, time.time_ns()
    plugin.heartbeat(force=True)
    while not stop:
        now_ns = time.time_ns()
        dt = (now_ns - last_ns) * 1e-9
        vx, vy, omega = read_twist(cfg)
        # The increment of a constant twist over dt (the SE(2) exponential).
        th = omega * dt
        a, b = (1.0, th / 2.0) if abs(th) < 1e-9 else (math.sin(th) / th, (1.0 - math.cos(th)) / th)
        step = [a * vx * dt - b * vy * dt, b * vx * dt + a * vy * dt, th]
        odom = compose(odom, step)
        travel, turn = math.hypot(step[0], step[1]), abs(step[2])
        var_theta, var_s = ALPHA[0] * turn + ALPHA[1] * travel, ALPHA[2] * travel + ALPHA[3] * turn

        def fill_odometry(o):
            o.sequence = sequence
            o.stamp.set(now_ns, bound_ns)
            o.pose.x, o.pose.y, o.pose.theta = odom
            o.twist.vx, o.twist.vy, o.twist.omega = vx, vy, omega
            o.increment_covariance[0] = o.increment_covariance[4] = var_s
            o.increment_covariance[8] = var_theta

        plugin.publish_odometry(fill_odometry)
        if origin is not None:
            def fill_pose(p):
                p.state, p.source = 2, 4  # tracking, external
                p.stamp.set(now_ns, bound_ns)
                p.pose.x, p.pose.y, p.pose.theta = compose(origin, odom)
                p.covariance[0] = p.covariance[4] = 0.01 ** 2
                p.covariance[8] = math.radians(0.2) ** 2
                p.twist.vx, p.twist.vy, p.twist.omega = vx, vy, omega
                p.scan_sequence = sequence

            plugin.publish_pose(fill_pose)
        sequence, last_ns = sequence + 1, now_ns
        deadline = time.monotonic() + period
        while not stop and time.monotonic() < deadline:
            plugin.heartbeat()
            time.sleep(max(0.0, min(Plugin.HEARTBEAT_S, deadline - time.monotonic())))


if __name__ == "__main__":
    main()

# The perception chain as a dora-rs dataflow: the pipeline's stages as dora nodes (src/main.rs),
# in the pipeline's topology. run.sh runs it with `dora run` and sets the environment
# (SWARM_START_UNIX_NS, SWARM_DORA_*).
nodes:
  - id: scanner-v0
    path: target/release/swarm-dora
    args: scanner 0
    outputs: [scan]
  - id: peer-v1
    path: target/release/swarm-dora
    args: scanner 1
    outputs: [scan]
  - id: peer-v2
    path: target/release/swarm-dora
    args: scanner 2
    outputs: [scan]
  - id: transform
    path: target/release/swarm-dora
    args: transform
    inputs:
      scan_v0: scanner-v0/scan
      scan_v1: peer-v1/scan
      scan_v2: peer-v2/scan
    outputs: [points]
  - id: segment
    path: target/release/swarm-dora
    args: segment
    inputs:
      points: transform/points
    outputs: [lines]
  - id: classify
    path: target/release/swarm-dora
    args: classify
    inputs:
      points: transform/points
      lines: segment/lines
    outputs: [candidates]
  - id: detect
    path: target/release/swarm-dora
    args: detect
    inputs:
      points: transform/points
      candidates: classify/candidates
    outputs: [detections, tracks, warning]
  - id: sink
    path: target/release/swarm-dora
    args: sink
    inputs:
      detections: detect/detections

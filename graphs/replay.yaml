# Perception regression harness: camera frames, IMU samples and arm states replayed from a
# recording into vision + fusion, and strategy in open loop (its setpoints are recorded on
# open_loop/setpoint; nothing commands an arm).  The recorded truth is replayed beside them,
# so the status line, the summary ("tracking error vs truth") and the report of the new
# recording judge the estimate against it.
#   python launcher.py graphs/replay.yaml                      (the latest default-graph run)
#   python launcher.py graphs/replay.yaml --set replay.file=runs/docking-sim-<utc>.mcap
#   python -m duav.report.replay_check runs/replay-A.mcap runs/replay-B.mcap
# Vision processes every frame in order (every_frame) and the replay waits for each frame's
# detection (lockstep), so two replays of one recording give the same detections and the
# same estimate within the tolerance docs/operator-guide.md states.  The graph stops by
# itself at the end of the recording.
name: replay
prefix: duav
zenoh:
  listen: ["tcp/127.0.0.1:7447"]
recording:
  enabled: true
  dir: runs
nodes:
  - id: replay
    run: replay
    params:
      file: runs/docking-sim-latest.mcap   # the recorder links the newest run here
      keys: [camera/image, imu, arm/state, sim/drone, sim/arm]
      images: keep                          # JPEG as recorded: vision decodes
      stop_graph_at_end: true
      # the recording's clock waits for vision's answer to each frame: fusion gets its
      # inputs in the same order on every run, however loaded the machine
      lockstep: {after: camera/image, until: vision/marker}

  - id: vision
    run: vision
    inputs: {image: camera/image}
    outputs: {marker: vision/marker}
    params: {method: dots, min_range_m: 0.20, every_frame: true}

  - id: fusion
    run: fusion
    inputs: {imu: imu, marker: vision/marker, arm: arm/state}
    outputs: {estimate: fusion/estimate}
    # every estimate published (no backlog skipping), the arm stamps as recorded (the
    # lockstep pauses would read as a clock skew): the same estimates on every run
    params: {estimator: gtsam, imu_profile: mti-28, vision_cov_convention: marker,
             backlog_s: null, arm_clock: stamps}

  - id: strategy
    run: strategy
    inputs: {estimate: fusion/estimate, arm: arm/state}
    outputs: {setpoint: open_loop/setpoint, state: strategy/state}
    # open loop on the recording's clock: its setpoints are recorded, nothing sends them
    params: {d_stalk_m: 0.40, d_prey_m: 0.25, spot_position_m: [0.28, 0.0, 0.50], clock: data}

  - id: recorder
    run: recorder
    nice: -10   # above ordinary work, beneath the realtime pipeline (graph.yaml says why)
    params: {images: jpeg, rate_mb_per_min: null}

# The default duav graph: the whole docking mission in simulation, no hardware.
#   python launcher.py graph.yaml            (Ctrl-C to stop; --duration S for a bounded run)
# A drone (MTi-28 IMU, gusting hover) approaches the arm; the arm spots it, watches,
# stalks, preys and catches it.  Simulation truth lives under sim/** and is read only by
# the simulators, the recorder and evaluation (tests/unit/test_architecture.py checks it).
name: docking-sim
prefix: duav
zenoh:
  listen: ["tcp/127.0.0.1:7447"]   # the launcher's embedded router; a laptop monitor connects here
recording:
  enabled: true
  dir: runs
# The quick start ends with the summary once the drone is docked (one catch cycle).
# --repeat N (or mission: {repeat: N}) waits for N cycles: catch, hold 2 s, release, the drone
# flies off to a seeded far point and back by a seeded path, Spot, ...; --keep-running: forever.
mission: {repeat: 1}
# Only those allowed reach the arm (docs/security.md): every session authenticates, the
# router denies by default, the monitor role only watches, the operator role may change
# parameters and command the strategy, and only the strategy publishes arm/setpoint.
# Credentials live outside the repository (~/.config/duav), made on the first run or by
# `python -m duav.security init`.  To reach the robot from a laptop, add a TLS listener:
#   listen: ["tcp/127.0.0.1:7447", "tls/0.0.0.0:7448"]   (plain TCP stays on loopback)
security:
  enabled: true
  roles:
    monitor: {users: [monitor]}       # read-only: subscribe, liveliness, read parameters
    operator: {users: [operator]}     # monitor + parameter changes + strategy commands
    graph: {users: [duav-graph]}      # this graph's launcher on another machine
nodes:
  # Simulators of devices that are not part of the robot PC (the drone, the KRC, the camera)
  # run on core 1 beneath the FRI loop; the operators the robot PC really runs keep core 0.
  # The control pipeline runs at realtime priorities (FRI loop 80 > KRC 70 > camera and
  # drone 30 > operators 20 > recorder 10, round robin), so other work on the
  # machine cannot starve it: measured at load average 17-20 on 2 cores, the mission docks
  # in ~12 s as on an idle machine, while without them Spot -> Watch alone took 29 s and
  # the drone was never caught (docs/reliability.md).
  - id: drone_sim
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: drone_sim
    realtime: {policy: rr, priority: 30}
    cpu: [1]
    # The grabber's physics: the drone is held once the TRUE flange is within 1 cm of the
    # TRUE marker while the grabber is engaged; released, it flies off and returns.
    inputs: {arm: sim/arm, grabber: arm/grabber}
    outputs: {imu: imu, truth: sim/drone}
    params:
      drone:
        motion: waypoints
        seed: 1
        # IMU positions in g [t_s, x, y, z]: wait far away, then approach and hover (gusts on top)
        waypoints: [[0, 1.30, 0.12, 0.52], [6, 1.30, 0.12, 0.52], [12, 0.76, 0.0, 0.45]]
        # the hover point, so that `--set drone_sim.drone.motion=random` (or hover, y_move)
        # moves the drone about the point the mission docks at, within the arm's reach
        center_g: [0.76, 0.0, 0.45]
        gust_amplitude_m: 0.004
        gust_bandwidth_hz: 0.5
      imu: {profile: mti-28, rate_hz: 200, seed: 1}

  # The KRC is another computer: its simulator runs below the loop's priority, so the loop
  # always preempts it and the graph's load on core 0 cannot distort the KRC's clock.
  - id: krc_sim
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: krc_sim
    cpu: [1]
    realtime: {policy: fifo, priority: 70}
    outputs: {truth: sim/arm}
    params: {sample_time_s: 0.001, remote_host: 127.0.0.1, remote_port: 49938, truth_rate_hz: 100}

  - id: camera_sim
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: camera_sim
    realtime: {policy: rr, priority: 30}
    cpu: [1]
    inputs: {drone: sim/drone, arm: sim/arm}
    outputs: {image: camera/image}
    params: {fps: 30, delay_s: 0.150,
             render: {seed: 1, scene: office, blur_px_per_substep: 2.0, blur_max_substeps: 8}}

  - id: vision
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: vision
    realtime: {policy: rr, priority: 20}
    cpu: [0]
    inputs: {image: camera/image}
    outputs: {marker: vision/marker}
    # The thesis found vision unreliable below 20 cm: closer poses are refused (out_of_range),
    # so fusion coasts on the IMU for the last centimetres of a catch.
    params: {method: dots, min_range_m: 0.20}
    # Two malloc arenas instead of one per thread: each 2.7 MB frame is copied on a Zenoh
    # receive thread and freed on the loop's; in the 60-minute soak its own memory grew
    # 53 -> 62 MB with Python's allocations flat. With two arenas (the 30-minute soak after)
    # it stayed at 51 MB for 20 minutes, then stepped to 60: not the cure (docs/reliability.md).
    # A heap trim every 30 s returns the free pages glibc keeps inside the heap; health says
    # how much (~23 MB a trim, paged back by the next frames). In the 60-minute soak with it,
    # vision's own memory was flat (60-64 MB); the trims are not shown to be why.
    env: {MALLOC_ARENA_MAX: "2", DUAV_MALLOC_TRIM_S: "30"}

  - id: fusion
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: fusion
    realtime: {policy: rr, priority: 20}
    cpu: [0]
    inputs: {imu: imu, marker: vision/marker, arm: arm/state}
    outputs: {estimate: fusion/estimate}
    params: {estimator: gtsam, imu_profile: mti-28, vision_cov_convention: marker}

  - id: strategy
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: strategy
    realtime: {policy: rr, priority: 20}
    cpu: [0]
    inputs: {estimate: fusion/estimate, arm: arm/state}
    outputs: {setpoint: arm/setpoint, state: strategy/state, grabber: arm/grabber}
    # Spot: a pose the LWR4+ reaches (IK within its joint limits; 0.28/0.50 was not: joint 4
    # ends on its limit and the arm stops 15 cm too high, the hovering marker cut off), high
    # and tilted 20 deg down so the whole marker is in view both far away and at the docking
    # hover point -- a lost track falls back here (tests/unit/test_graph_spot.py).
    # After a catch: hold the drone 2 s, release it, back to Spot for the next catch.
    params: {d_stalk_m: 0.40, d_prey_m: 0.25, spot_position_m: [0.38, 0.0, 0.70],
             spot_rpy_rad: [-1.9208, 0.0, -1.5708], after_catch: spot, release_after_s: 2.0}

  - id: fri_bridge
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: fri_bridge
    realtime: {policy: rr, priority: 20}
    cpu: [0]
    inputs: {setpoint: arm/setpoint}
    outputs: {state: arm/state}
    params: {shm_name: duav_fri, loop_node: fri, publish_hz: 250}

  - id: fri
    run: fri
    cpu: [1]
    realtime: {policy: fifo, priority: 80}
    restart: {policy: never}
    params: {listen_host: 127.0.0.1, port: 49938, krc_host: 127.0.0.1, shm_name: duav_fri}

  # The recorder is not on the control path: it runs beneath the realtime pipeline, at
  # SCHED_RR 10 (below every node above), unpinned, so it takes the spare time of both
  # cores before any ordinary work.  At the normal scheduler (nice -10, its fallback where
  # realtime is refused) it lost the CPU to the pipeline on a slowed machine, where the
  # realtime nodes took ~150 % of the two cores and a frame cost it ~7 ms: 42 % of the
  # camera frames of 6 missions went unrecorded, against 0.16 % at SCHED_RR 10 in the same
  # run, no small message lost in either (docs/results/docking-20261217T085326Z.json).  The
  # price on that saturated machine: the CPU it now gets is the router's and the pipeline's
  # (image -> setpoint p50 higher in 5 of 6 rounds; in the repeating mission 44 % of catch
  # attempts succeeded against 86 %, every cycle still a catch; docs/reliability.md).  The
  # other choice: realtime: {policy: other} here, the pipeline first, frames shed.  Pinned to core 0
  # it lost 9.9 % (docking-20261217T085755Z.json); pinned to core 1 beneath the simulators,
  # 179 of 388.  It once starved the launcher's router at SCHED_RR 10, dropping state
  # messages, when a frame took ~22 ms to encode (3.2 ms now); the router's rank is still
  # a niceness, the recorder's.  Falling behind all the same (its input backlog past
  # behind_mb, 40 MB, ~0.5 s of frames), it stores camera frames raw, unencoded, in
  # uncompressed chunks -- lossless, counted in health (degraded_frames), at most
  # raw_max_mb (300 MB) at once, and only while a raw frame is measured to store faster
  # than an encoded one (raw_cost_ratio) -- until it has caught up; frames are shed (counted,
  # shed_frames) only at the hard bound, queue_max_mb (128 MB), never the small messages.
  # Every camera frame is stored as JPEG (q90 for the mission; a long run settles at the
  # quality that holds 45 MB/min, >= q30), in pieces of 512 MB, stopping at 3 GB with a
  # warning in the status line from 80 % on (docs/operator-guide.md).
  - id: recorder
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    run: recorder
    realtime: {policy: rr, priority: 10}
    nice: -10   # its rank where realtime is refused, and the router's (the launcher's rank)
    env: {MALLOC_ARENA_MAX: "2"}  # as vision's: frames copied on Zenoh threads
    params: {images: jpeg, jpeg_quality: 90, jpeg_quality_min: 30, rate_mb_per_min: 45,
             burst_mb: 120, split_mb: 512, budget_mb: 3000}

  # The live Foxglove view (docs/foxglove.md): ws://127.0.0.1:8765, read-only, loopback.
  # Off by default; turn it on here or with: python launcher.py graph.yaml --enable foxglove
  - id: foxglove
    run: foxglove_view   # (not "foxglove": the module would shadow the SDK)
    enabled: false
    cpu: [1]   # like the recorder: not on the control path, below the loop's priority
    restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
    inputs: {arm: arm/state, estimate: fusion/estimate, truth: sim/drone, image: camera/image,
             marker: vision/marker, strategy: strategy/state, events: events/*}
    params: {port: 8765, image_hz: 2}

# The thesis experiment 4.2.2, "movement in Y with occlusion": the marker moves 25 cm in Y
# (A -> B) and back, an occluder hides it while it passes between A and B, and the arm
# follows it at the stalk distance (Prey and Catch are not allowed here).
# Run it three ways and compare (thesis table 4.1 and figure 4.4):
#   python -m duav.bench occlusion        (GTSAM fusion, the thesis EKF, vision only)
# or one way by hand:
#   python launcher.py graphs/occlusion.yaml --duration 30 --set fusion.estimator=ekf
name: occlusion
prefix: duav
zenoh:
  listen: ['tcp/127.0.0.1:7447']
recording: {enabled: true, dir: runs}
nodes:
- id: drone_sim
  restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
  run: drone_sim
  realtime: {policy: rr, priority: 30}
  cpu: [1]
  outputs: {imu: imu, truth: sim/drone}
  params:
    drone:
      motion: y_move
      seed: 1
      center_g: [0.8, 0.0, 0.5]   # A = -12.5 cm, B = +12.5 cm: the occluder band is between
      y_move_distance_m: 0.25
      y_move_duration_s: 2.0
      y_move_hold_s: 4.0
      gust_amplitude_m: 0.0
    imu: {profile: mti-28, rate_hz: 200, seed: 1}
    occlude_y_band_m: [-0.07, 0.07]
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
  params:
    fps: 30
    delay_s: 0.15
    render: {seed: 1, scene: office, blur_px_per_substep: 2.0, blur_max_substeps: 8}
- id: vision
  restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
  run: vision
  realtime: {policy: rr, priority: 20}
  cpu: [0]
  inputs: {image: camera/image}
  outputs: {marker: vision/marker}
  params: {method: dots, min_range_m: 0.2}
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
  outputs: {setpoint: arm/setpoint, state: strategy/state}
  params:
    d_stalk_m: 0.4
    d_prey_m: 0.25
    allowed_strategies: [idle, spot, watch, stalk]
    spot_position_m: [0.28, 0.0, 0.5]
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
- id: recorder
  restart: {policy: on-failure, max_restarts: 5, backoff_s: 0.5}
  run: recorder
  cpu: [0]
  nice: -10   # above ordinary work, beneath the realtime pipeline (graph.yaml says why)
  params:
    decimate: {camera/image: 30}

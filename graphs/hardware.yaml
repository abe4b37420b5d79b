# The docking mission on real hardware: a UVC webcam at the flange, the drone's IMU (an
# Xsens MT on a serial port, or a PX4/ArduPilot flight controller over MAVLink), and the
# real KUKA KRC over FRI.  Bring-up checklist: docs/hardware.md.
#   python launcher.py graphs/hardware.yaml --check     (validates; no device needed)
#   python launcher.py graphs/hardware.yaml
# Everything from vision on is the simulated graph's (graph.yaml), unchanged: only the
# three simulators are replaced (camera_sim -> camera, drone_sim -> imu, krc_sim -> the KRC).
name: docking-hw
prefix: duav
zenoh:
  listen: ["tcp/127.0.0.1:7447"]   # tcp/0.0.0.0:7447 to monitor from a laptop
recording:
  enabled: true
  dir: runs
nodes:
  - id: camera
    run: camera
    cpu: [0]
    outputs: {image: camera/image}
    params:
      source: /dev/duav_camera          # the udev name (docs/hardware.md), or /dev/video0
      camera_file: calib/camera.yaml    # python -m duav.vision.calibrate --camera 0 ... --out
      width: 1280
      height: 720
      fps: 30
      fourcc: MJPG
      buffer_size: 1
      passthrough_jpeg: true            # MJPEG frames go on as JPEG (vision decodes them)
      exposure_s: 0.008                 # manual exposure: a known mid-exposure stamp
      stamp_offset_s: 0.0               # the camera-IMU offset measured on a recorded run
    restart: {policy: on-failure, max_restarts: 3, backoff_s: 2.0}

  - id: imu
    run: xsens_imu                      # the IMU: xsens_imu or mavlink_imu (one line)
    cpu: [0]
    outputs: {imu: imu}
    params:
      xsens:                            # the thesis's MTi-28: legacy MTData, 100 Hz
        port: /dev/duav_xsens
        baud: 115200
        protocol: mtdata                # mtdata2 for MTi-1/10/100/600
        rate_hz: 100
        mounting: {rpy_deg: [0.0, 0.0, 0.0]}   # casing axes in the drone's FLU frame
      mavlink:                          # PX4/ArduPilot telemetry to this PC
        url: "udpin:0.0.0.0:14550"      # or /dev/ttyACM0 (with baud)
        imu_message: HIGHRES_IMU        # SCALED_IMU on ArduPilot boards without it
        imu_rate_hz: 200
        attitude_rate_hz: 100
        time_sync: fit
        mounting: {rpy_deg: [0.0, 0.0, 0.0]}   # flight controller FLU in the drone's FLU
    restart: {policy: on-failure, max_restarts: 3, backoff_s: 2.0}

  - id: vision
    run: vision
    cpu: [0]
    inputs: {image: camera/image}
    outputs: {marker: vision/marker}
    params: {method: dots, min_range_m: 0.20, camera_file: calib/camera.yaml}

  - id: fusion
    run: fusion
    cpu: [0]
    inputs: {imu: imu, marker: vision/marker, arm: arm/state}
    outputs: {estimate: fusion/estimate}
    # imu_profile/imu_rate_hz: the device's noise figures and rate (mti-630 for an MTi-600;
    # a flight controller's IMU needs its profile in duav/sim/imu.py PROFILES first)
    params: {estimator: gtsam, imu_profile: mti-28, imu_rate_hz: 100,
             vision_cov_convention: marker}

  - id: strategy
    run: strategy
    cpu: [0]
    inputs: {estimate: fusion/estimate, arm: arm/state}
    outputs: {setpoint: arm/setpoint, state: strategy/state}
    params: {d_stalk_m: 0.40, d_prey_m: 0.25, spot_position_m: [0.28, 0.0, 0.50]}

  - id: fri_bridge
    run: fri_bridge
    cpu: [0]
    inputs: {setpoint: arm/setpoint}
    outputs: {state: arm/state}
    params: {shm_name: duav_fri, loop_node: fri, publish_hz: 250}

  # The realtime loop on its own core (isolcpus=1 on the robot PC, docs/fri.md).  The KRC
  # sends from krc_host to port; its $FRI_CFG/FRIHOST must point at this PC.
  - id: fri
    run: fri
    cpu: [1]
    realtime: {policy: fifo, priority: 80}
    restart: {policy: never}
    params: {listen_host: 0.0.0.0, port: 49938, krc_host: 192.168.0.20, shm_name: duav_fri}

  - id: recorder
    run: recorder
    cpu: [0]
    nice: -10   # above ordinary work, beneath the realtime pipeline (graph.yaml says why)
    params:
      decimate: {camera/image: 3}   # 10 JPEG frames a second: enough for the time offset

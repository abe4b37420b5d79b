image_width: 1280
image_height: 720
camera_name: duav_sim
camera_matrix:
  rows: 3
  cols: 3
  data: [905.0, 0.0, 642.5, 0.0, 903.0, 357.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.045, 0.02, 0.0005, -0.0003, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [905.0, 0.0, 642.5, 0.0, 0.0, 903.0, 357.5, 0.0, 0.0, 0.0, 1.0, 0.0]

# A MEMS IMU at 200 Hz beside the receiver (Kalibr's imu.yaml keys, plus the extrinsic and the
# time offset of DESIGN section 4). Densities of a consumer-grade part, as in issue 18.
T_rx_imu:                      # maps points in the IMU frame into the receiver frame
  - [0.36236, -0.93204, 0.0, 0.03]
  - [0.93204, 0.36236, 0.0, -0.02]
  - [0.0, 0.0, 1.0, 0.04]
  - [0.0, 0.0, 0.0, 1.0]
time_offset: 0.003             # s, t_rx = t_imu + time_offset
update_rate: 200.0             # Hz
gyroscope_noise_density: 2.0e-4       # rad/s/sqrt(Hz)
accelerometer_noise_density: 2.0e-3   # m/s^2/sqrt(Hz)
gyroscope_random_walk: 2.0e-5         # rad/s^2/sqrt(Hz)
accelerometer_random_walk: 3.0e-4     # m/s^3/sqrt(Hz)
gyroscope_bias_std: 0.005             # rad/s, initial bias (prior and simulation)
accelerometer_bias_std: 0.05          # m/s^2

# The office of the paper's section 4.2 (Sensors 2022, 22, 5073).
version: 1
kind: office
room_m: [5.0, 5.0, 3.0]
leds_x: 5
leds_y: 5
power_w: 5.0
lambertian_order: 1.0
receiver: paper_office.yaml    # in datasets/receivers/ (design intrinsics)
noise_psd_A2_per_Hz: 2.1e-22
bandwidth_Hz: 1.0e6
# true intrinsics ~ N(design, diag(s_uv^2, s_uv^2, s_h^2)): calibration RMSE at 55 dB (Fig. 7)
intrinsics_sigma_uv_m: 1.17e-5
intrinsics_sigma_h_m: 2.60e-5
path:
  centre_m: [2.5, 2.5, 1.2]
  radius_m: 1.5
  z_amplitude_m: 0.2
  z_periods: 3
  samples: 100
grid:
  spacing_m: 0.2
  vertical_distances_m: [1.0, 1.5, 2.0, 2.5, 3.0]

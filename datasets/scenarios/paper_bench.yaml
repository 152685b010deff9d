# The calibration bench of the paper's section 4.1 (Sensors 2022, 22, 5073).
version: 1
kind: bench
leds_per_side: 5            # NL = 25
grid_side_m: 0.20           # 20 cm x 20 cm
led_height_m: 0.65          # LED plane height above the receiver, m
power_w: 1.0                # Pt
lambertian_order: 1.0       # gamma
receiver: paper_bench.yaml  # in datasets/receivers/ (true intrinsics of the simulated receiver)
design_intrinsics: {um: 0.0, vm: 0.0, h: 3.0e-3}   # start of the calibration, m
noise_psd_A2_per_Hz: 2.1e-22   # N0
bandwidth_Hz: 1.0e6            # B
poses: 4                    # NT
tilt_deg: 20.0              # theta_beta = pi/9

# The simulated receiver of the paper's section 4.1 with its TRUE intrinsics (km = (0.5, -0.3) mm,
# h = 3.0 mm). Noise: sigma_eta = sqrt(N0 B) / (2 sqrt(1 + 3 rho)) with N0 = 2.1e-22 A^2/Hz, B = 1 MHz.
version: 1
receiver:
  aperture_radius: 2.5e-3     # l, m
  qpd_radius: 5.0e-3          # m
  responsivity: 0.4           # Rp, A/W
  noise_correlation: 0.7      # rho
  intrinsics: {um: 0.5e-3, vm: -0.3e-3, h: 3.0e-3}   # m
  noise_std: 4.115274458765509e-9   # sigma_eta per quadrant, A

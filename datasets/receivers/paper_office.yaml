# The office receiver of the paper's section 4.2 with its DESIGN intrinsics (h = 2.8 mm, km = 0).
version: 1
receiver:
  aperture_radius: 2.5e-3
  qpd_radius: 5.0e-3
  responsivity: 0.4
  noise_correlation: 0.7
  intrinsics: {um: 0.0, vm: 0.0, h: 2.8e-3}
  noise_std: 4.115274458765509e-9   # sigma_eta per quadrant, A

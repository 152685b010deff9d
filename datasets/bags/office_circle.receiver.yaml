version: 1
receiver:
  aperture_radius: 0.0025
  qpd_radius: 0.005
  responsivity: 0.4
  noise_correlation: 0.7
  intrinsics: {um: 0.0, vm: 0.0, h: 0.003}
  noise_std: 1.262493544411869e-09

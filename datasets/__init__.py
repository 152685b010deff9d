"""Data shipped with qada-gtsam (installed as ``qada_gtsam.datasets``): LED maps, receivers,
scenario parameters, ``qada_msgs`` message definitions and sample bags. No code."""

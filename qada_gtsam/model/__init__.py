"""The QADA measurement model (numpy only): projection, aperture, channel, noise, usability, the
as-built areas, and ``predict_mu``, which every estimator calls; ``validation.py`` holds the input
checks. It is the bottom layer, with :mod:`qada_gtsam.intrinsics` and :mod:`qada_gtsam.config`
(the receiver's parameters and files, which its functions take): it imports nothing else of the
package."""

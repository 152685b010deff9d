"""The QADA measurement model (numpy only): projection, aperture, channel, noise, usability."""

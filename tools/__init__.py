"""The edge (installed as ``qada_gtsam.tools``): the ``qada`` command line (``cli.py`` and a
module per command or group: ``log_commands.py``, ``simulate_command.py``,
``evaluate_commands.py``, ``survey_commands.py``, ``studies/``), the bag reader and writer
(``bags/``), the TUM, calibration and figure files, and the reports. Each command parses its
options, reads files, calls one library function and writes. It may import anything below it;
nothing in the library imports it."""

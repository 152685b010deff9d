"""The study commands (``qada bound``, ``qada montecarlo``, ``qada compare``, ``qada reproduce``),
one module per study: each command parses its options, calls the study
(:mod:`qada_gtsam.experiments`) and prints its tables or JSON; ``common.py`` holds the groups, the
options several studies take and the statistics' table. They import the experiments and the
tools' option modules; the groups are filled in :mod:`qada_gtsam.tools.cli`."""

"""Monte Carlo studies of the paper's section 4 and of this project's issues: estimators beside
their bounds on the same draws, trackers on simulated logs. They import the pipelines, the
estimators, the bounds, the baselines and the simulation; not the command line, which calls them
(:mod:`qada_gtsam.tools.studies`)."""

"""Monte Carlo studies of the paper's section 4: estimators beside their bounds on the same draws."""

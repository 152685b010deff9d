"""What the estimators say about their estimates, shared by every role: the fit test
(``fit_test.py``, with its score test in ``score_test.py``), covariances (``covariance.py``; the
consider form of nuisance parameters, ``consider.py``), the observability diagnostic of estimated
receiver parameters (``observability.py``), the per-LED outlier test (``outliers.py``) and the
dark rule's selection and its correction (``dark_rule.py``). It imports the model, the
observations and the factors; no estimator imports upward into it, and it imports no estimator."""

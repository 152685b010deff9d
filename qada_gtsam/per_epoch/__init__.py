"""The per-epoch estimator: every epoch's pose from its own LEDs, the receiver's parameters known.
``estimate.py`` is the entry (``estimate_poses``, a single epoch a batch of one, and the trackers'
starts); ``batched_pose.py`` the one per-epoch Levenberg-Marquardt, batched over epochs (on
the epochs padded into arrays, ``padding.py``);
``start.py`` the closed-form starts; ``exclusion.py`` the one fault detection and exclusion;
``result.py`` the ``PoseEstimate`` and its flags; ``epoch_gate.py`` what ``--mode epoch`` reports
(reweighted, tested, second minima covered, second order: ``second_order_bias.py``);
``start_gate.py`` where an online tracker may start;
``noise_level.py`` an unknown noise level from per-epoch fits; ``reference_graph.py`` the GTSAM
graph of one epoch, the reference the tests hold the estimator against. It imports the shared
pieces below it (assessment, graphs, factors, the model and the observations), no other role."""

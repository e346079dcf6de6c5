# Search space of `semfuse tune --space`: the fusion noise settings, around the defaults.
#
# Only fusion.* settings can be tuned: the front-end runs once per sequence and the estimator is
# replayed over its fixes. Each parameter is a dotted key of the config with
#   type: float | int    low, high (inclusive), log: true to sample uniformly in log space
#   type: categorical    choices: [a, b, ...]
# Trial 0 is always the configuration given with --config / --set (where it lies in the space).
parameters:
  # Front-end fixes: ICP's covariances are optimistic; the scale and the floors set their weight.
  fusion.prior_scale: {type: float, low: 0.5, high: 20.0, log: true}  # default 3 (-)
  fusion.fix_floor_pos: {type: float, low: 0.0, high: 0.02}  # default 0.008 m
  fusion.fix_floor_rot_deg: {type: float, low: 0.0, high: 0.5}  # default 0 deg
  # Outlier handling of the fixes: the robust loss, its scale and the Mahalanobis gate.
  fusion.robust_loss: {type: categorical, choices: [none, huber, cauchy, tukey, geman_mcclure]}
  fusion.robust_threshold: {type: float, low: 1.0, high: 6.0}  # default 2.5 std devs
  fusion.gate.chi2: {type: float, low: 12.59, high: 100.0, log: true}  # default 40; 12.59: 6 dof at 0.95
  # Rangefinder.
  fusion.range_sigma: {type: float, low: 0.002, high: 0.1, log: true}  # default 0.01 m (+ 1 % of the range)
  fusion.range_loss_threshold: {type: float, low: 1.0, high: 5.0}  # default 2 std devs
  # IMU: one factor on the calibration's densities rather than the four densities themselves,
  # which would replace the calibration's values outright.
  fusion.imu.noise_scale: {type: float, low: 0.5, high: 5.0, log: true}  # default 1.5 (-)

pruning:
  enabled: true
  startup_trials: 5  # completed trials before any is pruned
  warmup_steps: 0  # sequences a trial evaluates before it can be pruned

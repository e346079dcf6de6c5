# semfuse defaults: every setting with its unit. Copy and edit, or override with --set.
reader:
  max_association_dt: 0.02  # colour/depth pairing tolerance (s)
  groundtruth_max_gap: 0.1  # longest ground-truth gap interpolated across (s)
  camera: null  # force TUM intrinsics instead of calibration.yaml / the folder name
  bag:  # ROS bag topics (null: guessed by type)
    color: null  # colour images: Image or CompressedImage
    depth: null  # depth on colour: Image 16UC1/mono16 mm, 32FC1 m, compressedDepth
    camera_info: null  # CameraInfo of the colour camera
    imu: null  # Imu; its frame_id is the body frame
    range: null  # Range of the downward rangefinder
    groundtruth: null  # PoseStamped or Odometry; /tf only when named here
    groundtruth_frame: null  # frame the ground truth is of (null: Odometry child, else IMU frame)
    detections: null  # vision_msgs/Detection2DArray to replay
frontend:
  detector:
    source: auto  # auto: replay detections.txt when the sequence has one, else the model
    kind: auto  # network output layout; auto picks it from the output shape
    model_path: null  # ONNX model file; null: the FastestDet (COCO) shipped with semfuse
    names_path: null  # class names file, one per line
    conf_threshold: 0.35  # box score threshold (-)
    iou_threshold: 0.45  # NMS overlap threshold (-)
    max_detections: 100  # boxes kept per frame
    threads: 1  # onnxruntime intra-op threads: the detector runs on the reading thread beside the front-end, so a second compute thread of its own competes with it
    class_map: {}  # rename detector classes to map classes
  lift:
    method: median  # robust statistic of the disc's depths (-)
    disc_radius_fraction: 0.3333333333333333  # disc radius / shorter box side (-)
    trim_fraction: 0.2  # trimmed mean: fraction cut from each end (-)
    background_mask: false  # keep only the nearest depth mode of the disc, not the wall behind (-)
    mode_bin: 0.03  # depth histogram bin width, relative to depth (-)
    mode_density: 0.01  # a bin is part of a mode with this fraction of the disc (-)
    mode_min_fraction: 0.2  # smallest mode, as a fraction of the disc's valid pixels (-)
    min_valid_pixels: 20  # objects with fewer valid depth samples are dropped (px)
    max_samples: 1500  # disc points sampled at most, on a regular grid (px)
    min_depth: 0.3  # depths below are invalid (m)
    max_depth: 8.0  # depths above are invalid (m)
    center_sigma_fraction: 0.05  # std of the box centre per box side (-)
  descriptors:
    kind: sift  # keypoint detector and descriptor (-)
    max_keypoints: 128  # strongest keypoints kept per box (-)
    ratio: 0.8  # Lowe's ratio test threshold (-)
    min_box_side: 16.0  # boxes with a shorter side get no descriptors (px)
    box_shrink: 0.05  # fraction of each box side cut from every edge (-)
    min_keypoint_size: 0.03  # smallest keypoint diameter / shorter box side (-)
    image_scale: 0.35  # keypoints are found on the image resized by this; OpenCV doubles it first (-)
    contrast_threshold: 0.01  # SIFT: smallest difference-of-Gaussian contrast (-)
    fast_threshold: 20  # ORB: FAST corner threshold (8-bit intensity)
    orb_features: 1500  # ORB: keypoints detected per frame at most (-)
  matching:
    use_descriptors: true  # rank and gate candidates by descriptors
    min_similarity: 0.04  # descriptor similarity below which a pair is no candidate
    min_described: 16  # in a pool ranked landmark by landmark, one with fewer stored descriptors than this stays a candidate whatever its similarity: a vote against landmarks of hundreds cannot judge it (-)
    max_candidates: 4  # candidate landmarks per object
    track_radius: 0.6  # with a predicted pose: gate around each object's prediction (m)
    track_growth: 3.0  # growth of that gate with the prediction's age (m/s)
    ambiguity_ratio: 2.0  # a frame too sparse for a pose gives an object to the estimator only when every other same-class landmark in the gate is this many times farther (-)
    edge_sigmas: 3.0  # edge tolerance in standard deviations
    edge_floor: 0.08  # smallest edge tolerance (m)
    surface_fraction: 0.25  # a lifted centre lies on the surface the camera sees, the landmark's on the average of the mapping views: for poses, an std along the ray of this fraction of the box's width in metres (-)
    height_floor: 0.08  # smallest relative-height tolerance (m)
    seeds: 8  # seeds the consistent set is grown from
    index_min_landmarks: 64  # classes with more landmarks are searched by descriptor index
    index_max_queries: 12  # an object's strongest descriptors looked up in that index: the lookups cost most of matching against a large map (-)
    exact_clique_max: 28  # exact maximum clique when candidates are at most this many
  pose:
    ransac_iterations: 200  # random triplets tried; all when fewer exist (-)
    inlier_threshold: 0.05  # inlier distance when no point covariances are given (m)
    chi2_threshold: 11.345  # inlier squared Mahalanobis distance with covariances, chi2 3 dof 0.99 (-)
    min_inliers: 3  # fewest inliers of an accepted pose (-)
    collinearity_ratio: 0.05  # 2nd/1st singular value of centred points below which they count as a line (-)
    sigma_floor: 0.002  # smallest point noise std assumed without covariances (m)
    seed: 0  # random seed when the caller passes no generator (-)
    gravity_sigma_deg: 2.0  # std of the IMU's down direction for two-object poses (deg)
    min_horizontal_separation: 0.3  # two objects closer than this in the horizontal plane give no heading: a vertical pair is rejected (m)
    height_sigma: 0.03  # std of the rangefinder's camera height as a measurement of two-object poses; a height more than three combined std off the objects' (the beam on an object) is left out (m)
  icp:
    pixel_stride: 8  # depth pixels averaged into one point per n x n block, the odometry's so that one vertex map serves both (px)
    max_depth: 4.0  # farther depth is ignored (m)
    voxel_size: 0.05  # source and target voxel size (m)
    max_source_points: 1000  # source points kept after voxelisation, evenly spread (-)
    max_correspondence_distance: 0.15  # pair distance of the first stage, the capture range (m)
    fine_correspondence_distance: 0.08  # pair distance of the final stage and the fitness (m)
    max_iterations: 30  # Gauss-Newton steps over both stages (-)
    robust_width: 1.0  # the final stage weighs pairs beyond robust_core by a Cauchy kernel of their excess, this many robust std of the residuals wide (0: least squares): a few pairs on edges and mixed pixels, centimetres off, would otherwise pull the pose off what the rest agree on (-)
    robust_core: 2.5  # pairs within this many robust std of the residuals keep their full weight in the final stage (0: a plain Cauchy kernel); down-weighting the Gaussian bulk drops the few pairs that hold a sparse scene's weak directions (-)
    convergence: 0.5  # a stage ends when a step is shorter than this many standard deviations of the estimate (Mahalanobis length under the pairs' information) (-)
    normal_radius: 0.15  # target plane-fit neighbourhood (m)
    normal_neighbours: 40  # neighbours per normal (-)
    smoothing_iterations: 2  # times target points are projected onto their local plane (-)
    min_fitness: 0.45  # fraction of source points with a pair, to accept: below half, a wrong pose can fit the part it overlaps as well as the right one (-)
    max_residual_scale: 2.0  # robust std of the residuals (1.4826 x their median absolute value, as the map's residual model was fitted) in units of their expected std, to accept; about 1 at a correct pose: a few pairs on edges and mixed pixels, off by centimetres at any pose, must not reject it (-)
    degeneracy_ratio: 0.002  # information eigenvalue / largest below which a direction is unconstrained (-)
    degenerate_sigma: 10.0  # std reported along unconstrained directions (m; rotation: m at rms range)
    shared_cell: 1.0  # cube within which pairs share one error of the target's surface, as the mapping views that made it share theirs: the residual model's shared part, measured in such cubes, enters the covariance once per cube, not once per pair (m)
    online_scale:
      enabled: true  # when ICP keeps rejecting consistent semantic poses only for residuals a similar factor above the map's model, scale the model by that factor (the sequence's depth is noisier than the map's residuals said)
      frames: 5  # such frames needed to rescale (-)
      window: 10.0  # they must fall within (s)
      spread: 1.5  # their factors agree: the largest at most this times the smallest
      max_factor: 10.0  # a larger factor is no noise model's error: never rescaled (-)
  odometry:
    pixel_stride: 8  # depth pixels averaged into one vertex per n x n block (px)
    max_depth: 4.0  # farther depth is ignored (m)
    max_points: 1200  # source vertices used at most, evenly spread (-)
    coarse_distance: 0.1  # pair distance of the first stage, the capture range (m)
    fine_distance: 0.03  # pair distance of the final stage and the fitness (m)
    min_facing: 0.2  # cosine of a target plane's normal to the previous camera's ray at least: surfaces seen edge-on pair nothing (-)
    max_iterations: 20  # Gauss-Newton steps at most (-)
    convergence: 0.5  # a stage ends at a step shorter than this many std devs (-)
    min_fitness: 0.5  # fraction of source vertices paired at the end, to accept
    degeneracy_ratio: 0.002  # information eigenvalue / largest below which a direction is free (-)
    degenerate_sigma: 1.0  # std reported along free directions (m; rotation: m at range): large enough to say nothing about one step, small enough for iSAM2 to invert beside well-measured directions
    corners: true  # also track image corners between the colour images and fit their reprojection errors with the depth's: a bare floor's texture holds what its flat depth cannot
    corner_min_free: 1  # corners join a step whose depth fails or leaves at least this many directions free (a bare floor or wall leaves three; a view of one wall and a desk edge, one): without a gyroscope nothing else measures the turn about a free axis (-)
    corner_min_fitness: 0.0  # corners also join a step whose depth pairs less than this fraction of its blocks: such a step rests on a minority of the view and its covariance does not know it (-; 0: never)
    max_corners: 150  # corners tracked (-)
    corner_spacing: 20  # least distance between corners (px)
    corner_round_trip: 0.5  # a corner tracked forward and back must land this close (px)
    corner_sigma: 0.7  # std of a tracked corner's position (px)
    corner_max_depth: 8.0  # corners on farther depth are not used (m): depth noise hardly moves a far corner's reprojection between frames, so farther than the depth's own use
    corner_coarse_gate: 20.0  # reprojection error a corner may have in the first stage (px); in the final stage three times its std
  use_icp: true  # refine semantic poses by ICP against map clouds
  use_odometry: true  # frame-to-frame depth odometry, for tracking and fusion
  map_tracking: true  # a frame without a semantic fix is aligned to the map's clouds from the predicted pose (ICP); accepted, it is a fix that needs no object, with the directions the geometry leaves free inflated
  map_tracking_max_sigma: 0.05  # map tracking runs only from a prediction whose position std (largest axis) is at most this: three of it must fall inside ICP's capture range, or ICP settles where it started and reports the geometry's confidence there (m)
  map_tracking_max_sigma_deg: 3.0  # and whose rotation std (largest axis) is at most this (deg)
  prior_search_directions: 3  # ICP from a prior wider than map tracking's limits (a prediction carried across a gap) starts also from seeds at 1 and 2 std along the prior's widest this many directions, and the accepted result of lowest cost wins: from the prior alone ICP settles in the nearest basin, often a wrong one (0: from the prior alone) (-)
  stale_prior: 0.2  # a prior nothing carried for longer than this (without an estimator's prediction, the estimate of a frame before a gap the odometry did not bridge, or the last fix) seeds no ICP and has no single objects associated from it: the camera may have turned anywhere meanwhile, while its covariance is still that of before (s)
  association_max_sigma: 0.5  # a frame without a fix has its objects associated with landmarks one by one only from a prediction whose position std (largest axis) is at most this (m)
  association_max_sigma_deg: 5.0  # and whose rotation std (largest axis) is at most this: turned by more, the nearest landmark of a class is often another (deg)
  two_object_poses: true  # with gravity from an IMU, two matched objects give a pose (roll and pitch from gravity, heading from the pair), refined by ICP like any other
  min_objects: 3  # frames with fewer lifted objects are skipped
  max_see_through: 0.15  # a fix is rejected when the frame's depth reads clearly beyond more than this share of the map's surface points in view (farther by 3 std of the depth noise, 5 cm and 3 % of the range): the pose puts surfaces where the camera saw free space (-)
  range_tolerance: 0.15  # a pose this far below the rangefinder's height is rejected (m)
  max_tilt_error: 15.0  # a pose that tilts the camera this far from the measured down direction is rejected: objects at similar heights (a desk's) match as well upside down (fr1/rpy's accelerometer alone: 1.9 deg median error, 11 at most) (deg)
  border_margin: 2.0  # boxes this close to the image edge count as truncated (px)
  tracking_timeout: 1.0  # a fix this recent gates candidates spatially (s)
  ignore_classes: [person, bicycle, car, motorcycle, motorbike, airplane, aeroplane, bus, train, truck, boat, bird, cat, dog, horse, sheep, cow, elephant, bear, zebra, giraffe]  # moving classes, neither mapped nor used to localize (names after class_map)
mapping:
  gate_sigmas: 3.0  # Mahalanobis gate for association (-)
  max_distance: 0.7  # farthest association distance (m)
  min_observations: 8  # landmarks seen less often are dropped
  min_score: 0.3  # detections below are not mapped
  max_descriptors: 300  # descriptors kept per landmark
  cloud_stride: 5  # depth pixels averaged into one point per n x n block of the keyframe clouds (px)
  novelty: 0.5  # a view's descriptors are added if similarity is below
  position_floor: 0.03  # std added to every landmark position (m)
  merge_distance: 0.35  # same-class landmarks closer than this are merged (m)
  merge_extent: 0.6  # or closer than this fraction of the smaller one's apparent size (-)
  fragment_distance: 1.0  # a landmark this close to a same-class one seen far more often... (m)
  fragment_ratio: 0.25  # ...at most this fraction as often, is a fragment of it and merged (-)
  merge_similarity: 0.25  # or within max_distance and this descriptor-similar: merged too (-)
  keyframe_distance: 0.4  # keyframe every this much travel (m)
  keyframe_angle: 12.0  # or this much rotation (deg): ICP localizes only where keyframes looked
slam:
  keyframe_distance: 0.15  # a keyframe every this much travel of the odometry (m)
  keyframe_angle: 8.0  # or this much rotation (deg)
  keyframe_interval: 1.0  # or this long at most (s)
  odometry_scale: 10.0  # multiplies the frame-to-frame odometry's std devs: its information counts neighbouring residuals as independent, and successive steps' errors are alike (-)
  closure_scale: 3.0  # multiplies the std devs of ICP against a keyframe (tracking and loop closures), for the same reason (-)
  corner_min_free: 1  # image corners join an odometry step whose depth leaves at least this many directions free: a map needs every direction measured, as frontend.odometry.corner_min_free (-)
  corner_min_fitness: 0.8  # image corners join an odometry step whose depth pairs less than this fraction of its blocks, as frontend.odometry.corner_min_fitness (-)
  icp_robust_core: 0.0  # the mapping tracker's ICP kernel core, as frontend.icp.robust_core (0: a plain Cauchy kernel, unlike localization's full-weight Gaussian bulk) (-)
  icp_robust_width: 3.0  # its width, as frontend.icp.robust_width (0: least squares) (-)
  attitude_sigma_deg: 2.0  # std of the up direction the accelerometer gives a keyframe, mostly unmodelled accelerations (deg)
  attitude_norm_tolerance: 1.0  # a keyframe's mean specific force since the keyframe before is taken for gravity while its norm is within this of gravity's (m/s^2)
  closure_radius: 1.0  # earlier keyframes this close are tried for a loop closure (m)
  closure_angle: 35.0  # whose view direction differs by at most this (deg)
  closure_gap: 0.0  # and that are at least this much earlier (0: the keyframes just before too, ICP between whole views holding the chain) (s)
  closure_candidates: 4  # closures tried per keyframe at most, the nearest first (-)
  loop_candidates: 2  # of those, this many the nearest of the keyframes at least loop_gap earlier: the nearest are otherwise the last few, which cannot undo the chain's drift (-)
  loop_gap: 10.0  # a keyframe this much earlier closes a loop (s)
  closure_gate: 22.46  # a closure is taken when its squared Mahalanobis distance to the graph's current relative pose, under both covariances, is below this (6 dof, 0.999) (-)
  robust_threshold: 3.0  # Cauchy kernel width of closures and object observations, in std devs: a false one that passes the gate cannot bend the map (-)
  landmark_gate: 11.34  # an object is an earlier landmark within this squared Mahalanobis distance (3 dof, 0.99) (-)
  landmark_floor: 0.05  # std added to an object's position as a landmark observation: a lifted centre is on the surface in view, the landmark between its views (m)
  object_closure_min: 3  # objects matched to earlier landmarks by the graph matcher, from no prediction, that make a loop closure (-)
  segment_min_keyframes: 2  # a segment the closures cannot join is left out (-)
fusion:
  estimator: isam2  # factor graph or EKF
  gravity_from: map  # world gravity: the map's -z (the format's convention), or the mean specific force at initialisation, for maps whose z is not up
  imu:
    gyro_noise_density: null  # rad/s/sqrt(Hz)
    accel_noise_density: null  # m/s^2/sqrt(Hz)
    gyro_random_walk: null  # rad/s^2/sqrt(Hz)
    accel_random_walk: null  # m/s^3/sqrt(Hz)
    noise_scale: 1.5  # multiplies all densities: margin for unmodelled effects (-)
  prior_scale: 3.0  # multiplies front-end fix std devs: ICP's are optimistic (-)
  odometry_scale: 20.0  # multiplies odometry std devs: its information counts neighbouring residuals as independent, and consecutive frames' errors are alike (-)
  odometry_gate: 22.46  # accept a keyframe's odometry below this squared Mahalanobis distance to the motion predicted without it (6 dof, 0.999) (-)
  use_objects: true  # a frame without an accepted fix contributes its objects associated with map landmarks one by one (off: full-pose fixes only)
  object_gate: 11.34  # chi-square gate of one object (3 dof; 11.34: 99 %)
  object_correlation_s: 0.4  # correlation time of one landmark's observation errors, as fix_correlation_s for fixes: a lifted centre is off by the face in view, which turns away slowly (s)
  object_floor: 0.08  # std added to each object's position: a lifted centre is on the surface the camera sees, the landmark averages several views (m)
  fix_floor_pos: 0.008  # std added to fix positions: the map's own error, which successive fixes share and no number of them averages away (m)
  fix_floor_rot_deg: 0.0  # std added to fix rotations (deg)
  fix_correlation_s: 0.05  # correlation time of fix errors: a fix this soon after the one before adds less than an independent one (s; 0: every fix independent)
  map_fix_correlation_s: 0.05  # the same for map-tracking fixes (source map) after the map fix before them: their error is that of the map's surfaces in view, which a drone leaves slowly (s)
  robust_loss: cauchy  # robust loss of semantic priors
  robust_threshold: 2.5  # robust loss scale (std devs)
  gate:
    chi2: 40.0  # accept a fix below this squared Mahalanobis distance (6 dof; above the Gaussian 0.999 quantile 22.5: fix errors are correlated in time, so heavier-tailed); a partial fix against the threshold of the same tail probability for the directions it holds (32.3 for three)
    relocalize_fixes: 4  # consistent rejected fixes that trigger a re-localization (-)
    relocalize_window: 2.0  # they must fall within (s)
    relocalize_min_span: 1.0  # and span at least this long (s): a mismatch repeated over a few frames must not move a well-supported estimate
    consistency_position: 0.25  # rejected fixes agree when their motion-corrected poses differ less (m)
    consistency_angle: 10.0  # and less than this (deg)
  init:
    fixes: 1  # mutually consistent fixes needed to initialise: one precise fix starts, IMU, rangefinder and odometry carry it, and a start the later fixes contradict is re-localized like a kidnap (-)
    lost_fixes: 3  # mutually consistent fixes that restart the EKF when every fix has been rejected for gate.relocalize_window (-)
    confirm_wait: 0.3  # a precise fix waits this long for a second that agrees with it, and starts alone (the frames since caught up) when none does and none contradicted it (a contradicted one gives way to the newest): where fixes come every frame a false one no longer starts the estimate, where they are sparse the start comes this much later (0: start from the first precise fix at once) (s)
    max_carry_gap: 0.2  # a fix some frames back starts the estimate (caught up to now) only if the frames since it spent no longer than this in all between frames that neither accepted odometry nor gyroscope samples link: the motion model alone cannot carry a start across such a gap (s)
    unconfirmed_window: 0.3  # a start that no later fix has confirmed (one fix, a re-localization) gives way to lost_fixes consistent fixes once every fix has been rejected for this long, instead of gate.relocalize_window: from a false first fix the IMU would carry the estimate far off within that longer window (s)
    window: 1.5  # they must fall within (s)
    max_speed: 3.0  # motion allowed between them (m/s)
    max_rate_deg: 500.0  # rotation allowed between them (deg/s)
    tolerance: 0.15  # position slack on top of the motion (m)
    precise_sigma: 0.05  # fixes whose position std is above this (objects alone, ICP holding only some directions) initialise only after the patience below (m)
    patience: 1.5  # how long after the first fix coarse ones may initialise: the wait for a precise fix, whose error would otherwise take seconds to leave the estimate (s)
  use_rangefinder: true  # fuse the rangefinder (off: for comparison)
  range_sigma: 0.01  # rangefinder noise std at zero range (m)
  range_sigma_relative: 0.01  # and its growth per metre of range, a time-of-flight ranger's (VL53L1X class): a tilted drone's beam reads 3.5 m at 2.3 m height, 4.5 cm noisy (-)
  range_correlation_s: 0.1  # correlation time of successive readings' errors (the attitude error they all see through a tilted beam): the EKF widens each update, iSAM2 each keyframe's factor (the median of its readings), by the Gauss-Markov factor over the time since the last (s; 0: independent)
  range_loss_threshold: 2.0  # Huber threshold (std devs)
  range_max_tilt_deg: 35.0  # beam tilt beyond: unused
  range_gate: 0.5  # readings this far from prediction: unused (m)
  keyframe_interval: 0.1  # time between estimator states (s)
  restart_interval: 3.0  # the graph restarts from its latest state's joint marginal this often, so its cost stays bounded; past poses are revised within it (s)
  dead_reckoning_window: 60.0  # without an accepted fix since the last restart, the graph restarts only after this long: a marginal taken while dead reckoning loses the growth of the uncertainty of what nothing observes (yaw, position) (s)
  initial_velocity_sigma: 0.5  # prior std of the first velocity (m/s)
  initial_gyro_bias_sigma: 0.01  # prior std of gyro bias (rad/s)
  initial_accel_bias_sigma: 0.1  # prior std of accel bias (m/s^2)
  fused_window: 0.5  # a frame is FUSED within this long after an accepted fix (s)
  motion:  # without a gyroscope: constant velocity and random walks; each estimator keeps its own walks, set with it (iSAM2 per keyframe, the EKF per frame): one value for both would change one's results
    rotation_walk: 1.0  # iSAM2: attitude random walk, it turns freely (rad/sqrt(s))
    position_walk: 0.05  # iSAM2: how far a keyframe may stray from constant velocity, per second (m/s)
    accel_density: 2.0  # iSAM2: white acceleration driving the velocity (m/s^2/sqrt(Hz))
    ekf_rotation_walk: 0.5  # EKF: attitude random walk, about 5 deg per frame at 30 Hz (rad/sqrt(s))
    ekf_accel_density: 1.0  # EKF: white acceleration driving the velocity (m/s^2/sqrt(Hz))
  attitude:  # without a gyroscope: roll and pitch from the mean accelerometer direction; iSAM2's attitude factor per keyframe and the EKF's gated tilt update per frame keep their own noise and tolerance, set with each
    sigma_deg: 3.0  # iSAM2: std of the up direction, per keyframe (deg)
    norm_tolerance: 1.0  # iSAM2: used while | |mean accel| - g | is below (m/s^2)
    window_s: 0.1  # both: the accelerometer's samples this long before a frame give its up direction; after a gap between frames, those over the gap would average the turns in it (s)
    ekf_sigma: 0.05  # EKF: std of the up direction, per frame, mostly unmodelled hand accelerations (rad)
    ekf_norm_tolerance: 0.5  # EKF: used while | |mean accel| - g | is at most (m/s^2)
    ekf_gate: 11.34  # EKF: squared Mahalanobis distance beyond which a tilt is skipped, not fused: a wrong sign convention (3 dof, 0.99) (-)
output:
  record: true  # write run.rrd (rerun) into the result folder
  image_every: 1  # colour and depth images recorded every n-th frame (long runs: 5-10)
  image_mb_per_min: 70.0  # images in run.rrd thinned to this many MB per minute of the sequence, depth first (MB/min; 0: every image)
  frames:  # TF frame names of result bags (REP 105)
    map: map  # fixed world frame the map's poses are in
    odom: odom  # odometry frame (one global estimator: map = odom)
    base_link: base_link  # the body (IMU) frame
    camera: camera_color_optical_frame  # the camera's optical frame

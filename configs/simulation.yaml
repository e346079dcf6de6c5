# semfuse simulate's defaults: every setting with its unit. Copy and edit (--config), or
# override with --set simulation.key=value.
simulation:
  camera:
    width: 640  # image width (px)
    height: 480  # image height (px)
    fx: 525.0  # focal length x (px)
    fy: 525.0  # focal length y (px)
    fps: 30.0  # frame rate (Hz)
    color_format: jpg  # colour image file format
    jpeg_quality: 92  # JPEG quality (percent)
    pixel_noise: 2.0  # image noise std (8-bit intensity units)
    pitch_deg: 15.0  # camera tilt below body x (deg)
    offset: [0.08, 0.0, 0.02]  # camera position in the body frame (m)
    latency: 0.0  # how long before its stamp each colour and depth image is captured: rendered at the camera's pose then, while the IMU, rangefinder and ground truth are stamped at their true times, as a driver stamping images on arrival does (TUM fr1's about 16 ms; 0: stamped at capture) (s)
  depth:
    min_range: 0.3  # closest measurable depth (m)
    max_range: 8.0  # farthest measurable depth (m)
    sigma_base: 0.002  # depth noise std at zero range (m)
    sigma_quadratic: 0.003  # depth noise growth: std = base + k z^2 (1/m)
    edge_jump: 0.05  # relative depth jump that marks an edge (-)
    edge_dropout: 0.6  # probability of losing edge pixels
    dark_albedo: 0.15  # albedo below which depth drops out
    dark_dropout: 0.7  # dropout probability on dark areas
    outlier_fraction: 0.004  # fraction of pixels with a random depth (salt and pepper)
    dropout: 0.0  # fraction of pixels lost at random (-)
    time_offset: 0.0  # depth image time minus colour image time: each depth image is rendered at the camera's pose then and stamped so, as an unsynchronised RGB-D camera's are (a Kinect's 10-20 ms; 0: synchronised streams; at most the readers' 20 ms pairing window) (s)
    readout: 0.0  # a rolling shutter's time from the depth image's first row to its last: each row is rendered at the camera's pose then, the image stamped at the middle row's (a Kinect's about 33 ms; 0: a global shutter) (s)
    flying_pixels: 0.0  # share of depth-edge pixels that report a depth between the two surfaces instead of dropping out, as a time-of-flight sensor's mixed pixels do (-)
    correlated_fraction: 0.7  # share of the noise variance that is smooth over correlation_px, as a structured-light sensor's matching window makes it: averaging pixels removes little of it (-)
    correlation_px: 8.0  # size of the smooth noise's patches (px)
    quantization: 0.0029  # inverse-depth step, the depth step at 1 m: disparity comes in equal steps, so depth steps grow with z^2 (Kinect v1: 1 / (8 f b), f 580 px, b 7.5 cm) (1/m; 0: none)
    depth_scale: 5000.0  # depth PNG units per metre
  imu:
    rate_hz: 200.0  # sample rate (Hz)
    gyro_noise_density: 0.00017  # gyro noise (rad/s/sqrt(Hz))
    accel_noise_density: 0.002  # accel noise (m/s^2/sqrt(Hz))
    gyro_random_walk: 2.0e-05  # gyro bias walk (rad/s^2/sqrt(Hz))
    accel_random_walk: 0.003  # accel bias walk (m/s^3/sqrt(Hz))
    gyro_bias_sigma: 0.005  # initial gyro bias std (rad/s)
    accel_bias_sigma: 0.05  # initial accel bias std (m/s^2)
  rangefinder:
    rate_hz: 50.0  # sample rate (Hz)
    sigma_base: 0.01  # noise std at zero range (m)
    sigma_relative: 0.01  # noise std per metre of range (-)
    min_range: 0.05  # shortest reported range (m)
    max_range: 4.0  # longest reported range (m)
    outlier_probability: 0.01  # chance of a spurious echo
    offset: [0.0, 0.0, -0.03]  # sensor position in the body frame (m)
  detector:
    min_pixels: 150  # visible pixels below which an object is missed
    min_box_side: 12.0  # shortest detectable box side (px)
    miss_rate: 0.03  # miss probability, unoccluded and near
    miss_per_occlusion: 0.6  # added miss probability at full occlusion (-)
    miss_per_metre: 0.06  # added miss probability per metre beyond 3 m
    box_jitter: 0.03  # corner noise std / box size (-)
    false_positive_rate: 0.1  # spurious boxes per frame (mean; more is no detector)
    confusion_rate: 0.02  # probability of a wrong class
    score_threshold: 0.25  # boxes below are not reported
  trajectory:
    aggressive_at: null  # start of the aggressive segment (s); default 40 % of a flight
    aggressive_duration: 2.5  # aggressive segment length (s)
    kidnap_at: null  # time of a kidnap (s); none if unset
    kidnap_yaw_deg: 180.0  # kidnap: rotation of the pose about the free area's centre (deg)
  gravity: 9.81  # gravity magnitude (m/s^2)
  start_time: 1000.0  # timestamp of the first sample (s)

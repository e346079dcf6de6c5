"""A mapping run's poses from its own sensors (SLAM): keyframes chained by the RGB-D odometry
and held to gravity, loops closed by ICP between keyframes and by objects seen again, the
objects landmarks of the same GTSAM graph (:mod:`fusion.slam.graph`), driven frame by frame
(:mod:`fusion.slam.tracker`). No I/O: :mod:`fusion.pipeline.mapping` runs it over a sequence."""

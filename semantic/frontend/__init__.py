"""The per-frame front-end, in the order a frame goes through it: detections lifted to 3D
(``lift``), described (``describe``), built into an object graph (``graph``), matched to the map
(``match``), a pose from the consistent set (``pose``), refined against the map's clouds
(``icp``, on ``pointplane``'s Gauss-Newton), the motion since the previous frame
(``odometry``); ``localizer`` runs the semantic stages, ``step`` the whole front-end, and
``measurement`` holds what it reports.
"""

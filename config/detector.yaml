# Parameters of the `detector` node (ROS 2 params file: `--ros-args --params-file config/detector.yaml`).
# The graph runner's config/nodes.yaml may carry the same keys under `detector:`.
detector:
  ros__parameters:
    weights: ""                 # empty = the shipped models/cubesat_detector_v2.pt
    score_threshold: 0.3        # operating threshold (recall / FP figures in the README use it)
    nms_iou: 0.5
    input_size: [320, 192]      # network input [w, h] px (multiples of 32); 853x480 frames are resized to it
    threads: 1                  # torch CPU threads (the latency goal is one core)
    tta_views: 1                # 1, 2 (+ left-right mirror) or 4 (+ up-down mirrors): finer boxes, more CPU
    max_detections: 10
    publish_debug_image: false  # /detector/debug_image (rgb8, boxes drawn)
    diagnostics_period_s: 1.0   # /diagnostics period (s, wall clock)

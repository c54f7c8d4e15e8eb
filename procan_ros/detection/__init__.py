"""The CubeSat detector (issue 4): synthetic data from the world's camera, a small YOLO-style
one-stage detector in torch, its training, evaluation, an OpenCV baseline and the weights loader.

Modules (ROS-free; the ``detector`` node wraps :mod:`procan_ros.detection.inference`):

* :mod:`.appearance` — CubeSat texture variants, backgrounds (space, Earth limb), lighting, sensor
  effects; each split draws from its own pools (the ``shifted`` split holds some out);
* :mod:`.scene` — the PyBullet scene: the real robot URDF (the capture cage in front of the camera),
  the CubeSat model, the world's camera model; renders an image and its ground-truth box;
* :mod:`.dataset` — the generator (deterministic by seed) and the YOLO-format directory layout;
* :mod:`.model` — the network, its target encoding and decoding (+ NMS);
* :mod:`.refine` — its second stage: the learned sub-pixel refinement of each box edge;
* :mod:`.weights` — saving/loading the shipped weights (format and model-version checks);
* :mod:`.inference` — ``Detector``: image (H, W, 3) uint8 → boxes in image pixels;
* :mod:`.train`, :mod:`.evaluate`, :mod:`.baseline_opencv`.

Pixel convention everywhere: u right, v down, the centre of the top-left pixel is (0, 0), so an
image of width W spans u ∈ [−0.5, W − 0.5]. Boxes are (u_min, v_min, u_max, v_max) in pixels of
the full camera image (853 × 480 by default).
"""

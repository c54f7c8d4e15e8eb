"""The CubeSat detector: synthetic data, metrics, weights loader, shipped weights, and the node."""
import subprocess
import sys
import time

import numpy as np
import pybullet
import pytest
import torch

from procan_ros.detection import dataset as ds
from procan_ros.detection.evaluate import average_precision, match, metrics, run_detector
from procan_ros.detection.model import MODEL_VERSION, CubeNet, decode, nms
from procan_ros.detection.refine import HALF, STRIP_H, apply_offsets, extract_strips, target_offsets
from procan_ros.detection.weights import (WeightsError, default_weights_path, load_backbone_state, load_weights,
                                          save_weights)
from node_process import stop_node

#: floors the shipped weights must reach on the small set generated below (README states them)
# (the v2 weights give mAP@0.5 1.000, mAP@0.5:0.95 0.966, median centre error 0.96 px on it; without
# the edge refiner — stage 1 alone, as v1 — 1.000, 0.854, 3.7 px, so a broken refiner fails too)
MAP50_FLOOR = 0.90
MAP50_95_FLOOR = 0.90
CENTRE_MEDIAN_CEILING_PX = 2.0
FLOOR_SET = ("test", 4242, 48)   # split, seed, images (not the evaluation's seed)


@pytest.fixture(scope="module")
def floor_set():
    split, seed, n = FLOOR_SET
    images, boxes = [], []
    for img, box, _ in ds.iterate(split, seed, n):
        images.append(img)
        boxes.append(np.zeros((0, 4)) if box is None else np.asarray(box)[None])
    return np.stack(images), boxes


def test_ground_truth_box_is_the_rendered_silhouette():
    scene = ds._scene()
    tilted = np.array([0.2, 0.4, 0.1, 0.9]) / np.linalg.norm([0.2, 0.4, 0.1, 0.9])
    for p, q in (((0.04, -0.03, 0.35), tilted), ((0.3, 0.1, 0.45), tilted), ((0.0, 0.0, 0.14), [0, 0, 0.2, 0.98])):
        scene.set_cube(p, np.asarray(q) / np.linalg.norm(q))
        assert not scene.cube_hits_robot()
        box, area, inside = scene.ground_truth_box()
        _, _, _, _, seg = pybullet.getCameraImage(853, 480, scene.view, scene.proj,
                                                  renderer=pybullet.ER_TINY_RENDERER, physicsClientId=scene.client)
        ys, xs = np.nonzero(np.asarray(seg).reshape(480, 853) == scene.cube)
        mask_box = np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])
        # the cage rods may hide a strip of a near CubeSat: the box is amodal, never smaller
        assert np.all(np.abs(mask_box - box) < 2.0) or (box[0] <= mask_box[0] + 1 and box[2] >= mask_box[2] - 1)
        assert inside <= area + 1e-6
    scene.set_cube((0.0, 0.0, 0.16), [0, 0, 0, 1])
    assert not scene.cube_hits_robot()       # inside the cage, clear of the net panels
    scene.set_cube((0.0, 0.0, 0.14), tilted)
    assert scene.cube_hits_robot()           # tilted, its corners reach the panels
    scene.set_cube((0.12, 0.0, 0.16), [0, 0, 0, 1])
    assert scene.cube_hits_robot()           # through the cage's side panel: the generator rejects it


def test_generator_is_deterministic_by_seed_and_splits_differ():
    a = ds.render_sample("test", 11, 3)
    b = ds.render_sample("test", 11, 3)
    c = ds.render_sample("test", 12, 3)
    assert np.array_equal(a[0], b[0]) and a[2] == b[2]
    assert not np.array_equal(a[0], c[0])
    s = ds.render_sample("shifted", 11, 3)[2]
    from procan_ros.detection import appearance as app
    assert s["look"] in app.SHIFTED_LOOKS and s["background"] in app.SHIFTED_BACKGROUNDS
    assert a[2]["look"] in app.TRAIN_LOOKS and a[2]["background"] in app.TRAIN_BACKGROUNDS
    assert not set(app.SHIFTED_LOOKS) & set(app.TRAIN_LOOKS)


def test_yolo_directory_round_trip(tmp_path):
    meta = ds.write_set(tmp_path / "s", "train", 5, 4, store_size=(320, 192))
    images, boxes, meta2 = ds.load_set(tmp_path / "s")
    assert images.shape == (4, 192, 320, 3) and meta2["seed"] == 5
    for b, sample in zip(boxes, meta["samples"]):
        if sample["empty"]:
            assert len(b) == 0
        else:
            full = (b + 0.5) * np.array([853 / 320, 480 / 192] * 2) - 0.5
            np.testing.assert_allclose(full[0], sample["box_px"], atol=1e-2)


def test_metrics_and_nms():
    gts = [np.array([[10.0, 10, 50, 50]]), np.zeros((0, 4)), np.array([[100.0, 100, 140, 160]])]
    perfect = [np.array([[10.0, 10, 50, 50, 0.9]]), np.zeros((0, 5)), np.array([[100.0, 100, 140, 160, 0.8]])]
    assert average_precision(perfect, gts, 0.5) == pytest.approx(1.0)
    shifted = [d + np.array([30.0, 0, 30, 0, 0]) for d in perfect[:1]] + perfect[1:]
    assert average_precision(shifted, gts, 0.5) == pytest.approx(0.5 * 51 / 101)  # FP first, half the recall
    fp = [perfect[0], np.array([[0.0, 0, 5, 5, 0.95]]), perfect[2]]   # a confident false positive first
    assert average_precision(fp, gts, 0.5) < 1.0
    m = metrics([d + np.array([1.0, 2, 1, 2, 0]) for d in perfect], gts, 0.5)
    assert m["recall"] == 1 and m["centre_err_median_px"] == pytest.approx(np.hypot(1, 2))
    assert match(perfect, gts, 0.85)["tp"] == 1            # the 0.8 box is below the threshold
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], float)
    assert list(nms(boxes, np.array([0.5, 0.9, 0.7]), 0.5)) == [1, 2]


def test_decode_finds_a_planted_peak():
    out = torch.full((1, 5, 24, 40), -8.0)
    out[0, 1:] = np.log(2.0)                  # 16 px to every edge
    out[0, 0, 10, 20] = 4.0
    det = decode(out, 0.3, 0.5)[0]
    assert len(det) == 1
    np.testing.assert_allclose(det[0, :4], [20.5 * 8 - 16, 10.5 * 8 - 16, 20.5 * 8 + 16, 10.5 * 8 + 16], atol=1e-3)


def test_edge_strips_are_canonical_and_offsets_round_trip():
    img = np.zeros((192, 320, 3), np.uint8)
    img[50:90, 100:160] = 200                      # object spans edge px x 100..160, y 50..90
    box = np.array([[100.0, 50.0, 160.0, 90.0]])
    strips = extract_strips(img, box)
    assert strips.shape == (4, 10, STRIP_H, 16)
    for k in range(4):                             # every edge: outside on the left, inside on the right
        mean = strips[k, 0]
        mid = mean[STRIP_H // 2]
        assert mid[HALF - 1] < 0.05 and mid[HALF] > 0.7, (k, mid)
        assert np.all(strips[k, 9] == 1.0)         # all inside the image
    # a coarse box 2.5 px too far out on the left: the step moves 2.5 columns inwards (sub-pixel)
    s = extract_strips(img, np.array([[97.5, 50.0, 160.0, 90.0]]))[0, 0, STRIP_H // 2]
    assert s[HALF + 1] < 0.05 and s[HALF + 3] > 0.7 and 0.2 < s[HALF + 2] < 0.6
    # a box cut by the image border: the columns beyond it are marked outside
    edge = extract_strips(img, np.array([[0.0, 50.0, 40.0, 90.0]]))[0, 9, STRIP_H // 2]
    assert np.all(edge[:HALF - 1] == 0) and np.all(edge[HALF:] == 1)
    coarse = np.array([[97.0, 52.0, 163.0, 88.5], [10.0, 10.0, 30.0, 40.0]], np.float32)
    gt = np.array([[100.0, 50.0, 160.0, 90.0], [11.0, 9.0, 29.0, 41.0]], np.float32)
    np.testing.assert_allclose(apply_offsets(coarse, target_offsets(coarse, gt)), gt, atol=1e-5)


def test_weights_loader_rejects_bad_files(tmp_path):
    with pytest.raises(WeightsError, match="not found.*train-detector"):
        load_weights(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a torch file" * 10)
    with pytest.raises(WeightsError, match="unreadable.*git checkout"):
        load_weights(junk)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(WeightsError, match="not a procan CubeSat detector"):
        load_weights(tmp_path / "other.pt")
    good = tmp_path / "good.pt"
    save_weights(good, CubeNet(), (320, 192), {}, {})
    model, meta = load_weights(good)
    assert meta["input_size"] == [320, 192]
    blob = torch.load(good, weights_only=True)
    blob["model_version"] = 99
    torch.save(blob, tmp_path / "future.pt")
    with pytest.raises(WeightsError, match="version 99"):
        load_weights(tmp_path / "future.pt")
    blob["model_version"] = 1                  # a one-stage (v1) file: refused by the v2 loader
    torch.save(blob, tmp_path / "v1.pt")
    with pytest.raises(WeightsError, match="version 1"):
        load_weights(tmp_path / "v1.pt")
    assert load_backbone_state(tmp_path / "v1.pt")["model_version"] == 1   # but usable as a stage-1 start
    with pytest.raises(WeightsError):
        load_backbone_state(tmp_path / "other.pt")
    blob["model_version"] = MODEL_VERSION
    blob["state_dict"] = {k: v for k, v in list(blob["state_dict"].items())[:-2]}
    torch.save(blob, tmp_path / "partial.pt")
    with pytest.raises(WeightsError, match="do not fit"):
        load_weights(tmp_path / "partial.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:5000])
    with pytest.raises(WeightsError):
        load_weights(truncated)


def test_shipped_weights_reach_the_map_floor(floor_set):
    from procan_ros.detection.inference import Detector

    path = default_weights_path()
    assert path.is_file() and path.stat().st_size <= 10 * 1024 * 1024
    det = Detector(None, threads=1)
    assert det.meta["model_version"] == MODEL_VERSION and det.meta["recipe"]["command"]
    images, gts = floor_set
    dets = run_detector(det, images, (853, 480))
    m = metrics(dets, gts, det.score_threshold)
    assert m["map50"] >= MAP50_FLOOR, m
    assert m["map50_95"] >= MAP50_95_FLOOR, m
    assert m["centre_err_median_px"] <= CENTRE_MEDIAN_CEILING_PX, m


# ------------------------------------------------------------------------------------------ node

def _start_node(env, *params):
    args = [sys.executable, "-m", "procan_ros.nodes.detector", "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_node_refuses_missing_weights_and_bad_parameters(ros_environment, tmp_path):
    p = _start_node(ros_environment, f"weights:={tmp_path / 'nothing.pt'}")
    out = p.communicate(timeout=60)[0]
    assert p.returncode == 2, out
    assert "weights" in out and "not found" in out and "train-detector" in out
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    p = _start_node(ros_environment, f"weights:={bad}")
    out = p.communicate(timeout=60)[0]
    assert p.returncode == 2 and "unreadable" in out, out
    p = _start_node(ros_environment, "input_size:=[320, 190]")
    out = p.communicate(timeout=60)[0]
    assert p.returncode == 2 and "input_size" in out, out


def test_node_detects_keeps_the_header_and_counts_bad_frames(ros_environment, floor_set):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image, PointCloud2

    from procan_ros.detection_msg import msg_to_boxes
    from procan_ros.image_conversion import numpy_to_image

    images, gts = floor_set
    k = next(i for i, g in enumerate(gts) if len(g) and (g[0, 2] - g[0, 0]) > 60 and g[0, 0] > 5 and g[0, 1] > 5
             and g[0, 2] < 847 and g[0, 3] < 474)   # a whole, mid-sized CubeSat
    proc = _start_node(ros_environment, "diagnostics_period_s:=0.2", "publish_debug_image:=true")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("detector_probe", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    dets, diag, debug = [], {}, []
    node.create_subscription(PointCloud2, "/detector/detections", dets.append,
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(Image, "/detector/debug_image", debug.append, qos_profile_sensor_data)
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diag.update({kv.key: kv.value for s in m.status if s.name == "detector"
                                                    for kv in s.values}), 10)
    pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    try:
        deadline = time.monotonic() + 40
        while (pub.get_subscription_count() == 0 or "frames_received" not in diag) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert proc.poll() is None and "frames_received" in diag, "detector did not come up"
        good = numpy_to_image(images[k], "rgb8")
        good.header.frame_id = "camera_optical"
        good.header.stamp.sec, good.header.stamp.nanosec = 12, 345
        mono = numpy_to_image(images[k][:, :, 0], "mono8")
        short = numpy_to_image(images[k], "rgb8")
        short.data = bytes(short.data)[:-100]
        bgr = numpy_to_image(images[k][:, :, ::-1], "bgr8")
        bgr.header.stamp.sec = 13
        sent = 0
        for msg in (mono, short):
            pub.publish(msg)
            sent += 1
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.02)
        # one frame at a time: the node processes only the latest, so a frame published right
        # behind another replaces it (back to back, the rgb8 frame was never seen in one CI run)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not ({12, 13} <= {d.header.stamp.sec for d in dets}):
            for msg in (good, bgr):
                if msg.header.stamp.sec in {d.header.stamp.sec for d in dets}:
                    continue
                pub.publish(msg)
                sent += 1
                t_end = time.monotonic() + 0.3
                while time.monotonic() < t_end:
                    ex.spin_once(timeout_sec=0.02)
        by_sec = {d.header.stamp.sec: d for d in dets}
        assert {12, 13} <= set(by_sec), f"no detections for the good frames ({len(dets)} messages)"
        m = by_sec[12]
        assert m.header.frame_id == "camera_optical" and m.header.stamp.nanosec == 345
        boxes = msg_to_boxes(m)
        assert len(boxes) >= 1
        b, g = boxes[0], gts[k][0]
        assert abs((b.u_min + b.u_max) / 2 - (g[0] + g[2]) / 2) < 10
        assert abs((b.v_min + b.v_max) / 2 - (g[1] + g[3]) / 2) < 10
        b13 = msg_to_boxes(by_sec[13])[0]          # bgr8 is converted: same answer as rgb8
        assert abs(b13.u_min - b.u_min) < 1.0 and abs(b13.v_max - b.v_max) < 1.0
        # diagnostics: the two bad frames rejected; every received frame accounted for
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            c = {key: int(diag.get(key, -1)) for key in ("frames_received", "frames_processed",
                                                         "frames_dropped", "frames_rejected")}
            if c["frames_received"] == c["frames_processed"] + c["frames_dropped"] + c["frames_rejected"] \
                    and c["frames_processed"] == len(dets) and c["frames_rejected"] == 2:
                break
        assert c["frames_rejected"] == 2, diag
        assert c["frames_received"] == c["frames_processed"] + c["frames_dropped"] + c["frames_rejected"], diag
        assert c["frames_received"] <= sent and c["frames_processed"] == len(dets), (diag, len(dets))
        assert float(diag["latency_ms_median"]) > 0
        assert debug and debug[-1].encoding == "rgb8" and debug[-1].width == 853
        assert proc.poll() is None
    finally:
        out = stop_node(proc, ex, node, ctx)
    assert "dropped" in out and proc.returncode == 0, out

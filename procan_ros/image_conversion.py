"""sensor_msgs/Image <-> numpy without cv_bridge (honours ``step`` and ``encoding``)."""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import Image

CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}


def numpy_to_image(array: np.ndarray, encoding: str = "rgb8", header=None) -> Image:
    """(H, W, C) or (H, W) uint8 array -> Image (row-major, step = W * C)."""
    if encoding not in CHANNELS:
        raise ValueError(f"unsupported encoding {encoding!r}; supported: {sorted(CHANNELS)}")
    arr = np.ascontiguousarray(array, dtype=np.uint8)
    channels = CHANNELS[encoding]
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != channels:
        raise ValueError(f"array of shape {array.shape} does not fit encoding {encoding}")
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels
    msg.data = arr.tobytes()
    return msg


def image_to_numpy(msg: Image) -> np.ndarray:
    """Image -> (H, W, C) uint8 array (a copy). Raises ValueError for an unsupported encoding or a
    buffer whose size does not match height × step."""
    if msg.encoding not in CHANNELS:
        raise ValueError(f"unsupported encoding {msg.encoding!r}")
    channels = CHANNELS[msg.encoding]
    if msg.width == 0 or msg.height == 0 or msg.step < msg.width * channels:
        raise ValueError(f"inconsistent image geometry {msg.width}x{msg.height} step {msg.step}")
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if buf.size != msg.height * msg.step:
        raise ValueError(f"image buffer has {buf.size} bytes, expected {msg.height * msg.step}")
    rows = buf.reshape(msg.height, msg.step)[:, :msg.width * channels]
    return rows.reshape(msg.height, msg.width, channels).copy()

"""The one decoder (and encoder layout) of raw sensor_msgs/Image, for every reader: training from
bags, fusion_node, the views tool, `rvt-ros echo`. A message is read by its fields alone (height,
width, encoding, is_bigendian, step, data), so rclpy messages and rosbags messages both work.

    rgb = color_image(msg)      # rgb8, bgr8, rgba8, bgra8, mono8 -> (H, W, 3) uint8 RGB
    depth = depth_image(msg)    # 32FC1 -> (H, W) float32 m (NaN = no return); 16UC1 -> uint16 mm (0 = no return)
    array = decode_image(msg)   # any layout of LAYOUTS or 32FC<n>: (H, W) or (H, W, C), its own channel order
"""
from __future__ import annotations

import sys

import numpy as np

#: encoding -> (dtype, channels) of the raw layouts we read and write (plus 32FC<n>, any n).
LAYOUTS = {
    "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4), "mono8": (np.uint8, 1),
    "32FC1": (np.float32, 1), "16UC1": (np.uint16, 1),
}
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("32FC1", "16UC1")  # metres | millimetres


def layout(encoding: str) -> tuple[type, int]:
    """(dtype, channels) of an encoding. Raises ValueError for one we do not read."""
    if encoding in LAYOUTS:
        return LAYOUTS[encoding]
    if encoding.startswith("32FC") and encoding[4:].isdigit() and int(encoding[4:]) > 0:
        return np.float32, int(encoding[4:])
    raise ValueError(f"unsupported image encoding {encoding!r} (supported: {', '.join(LAYOUTS)}, 32FC<n>)")


def decode_image(msg) -> np.ndarray:
    """The image's pixels: (H, W) for one channel, else (H, W, C), in native byte order. Rows may be
    padded (step > width * pixel size). Raises ValueError on an unknown encoding or too few bytes."""
    dtype, channels = layout(msg.encoding)
    itemsize = np.dtype(dtype).itemsize
    row_bytes = msg.width * channels * itemsize
    data = msg.data
    buf = np.asarray(data, dtype=np.uint8) if isinstance(data, list) else np.frombuffer(data, dtype=np.uint8)
    if msg.step < row_bytes or buf.size < msg.step * msg.height:
        raise ValueError(f"image {msg.width}x{msg.height} {msg.encoding}: {buf.size} bytes is too short (step {msg.step})")
    rows = buf[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row_bytes]
    out = np.ascontiguousarray(rows).view(dtype)
    if itemsize > 1 and bool(msg.is_bigendian) != (sys.byteorder == "big"):
        out = out.byteswap()
    return out.reshape(msg.height, msg.width, channels) if channels > 1 else out.reshape(msg.height, msg.width)


def color_image(msg) -> np.ndarray:
    """A colour image -> (H, W, 3) uint8 RGB (alpha dropped, mono repeated). Raises ValueError for
    an encoding that is not one of COLOR_ENCODINGS."""
    if msg.encoding not in COLOR_ENCODINGS:
        raise ValueError(f"colour image encoding {msg.encoding!r} not supported (need one of {', '.join(COLOR_ENCODINGS)})")
    a = decode_image(msg)
    if msg.encoding == "mono8":
        return np.repeat(a[..., None], 3, axis=2)
    if msg.encoding in ("bgr8", "bgra8"):
        a = a[..., 2::-1]
    return np.ascontiguousarray(a[..., :3])


def depth_image(msg) -> np.ndarray:
    """A depth image -> (H, W) float32 metres (32FC1) or uint16 millimetres (16UC1), as
    rvt_ros.perception reads them. Raises ValueError for another encoding."""
    if msg.encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth image encoding {msg.encoding!r} not supported (need {' or '.join(DEPTH_ENCODINGS)})")
    return decode_image(msg)


def camera_image(msg, kind: str) -> np.ndarray:
    """kind "color" -> color_image(msg); "depth" -> depth_image(msg)."""
    return color_image(msg) if kind == "color" else depth_image(msg)

"""sensor_msgs/PointCloud2 <-> numpy for clouds of x, y, z, rgb (the PCL layout RViz shows in colour).

Layout: 16 bytes per point, float32 x, y, z at offsets 0, 4, 8 and `rgb` at 12: a float32 field whose
bits are the uint32 0x00RRGGBB (the PCL / RViz convention). Dense (no NaN points), little-endian.
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from rvt_ros.core.franka import BASE_FRAME

_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
_FIELD_DTYPES = {PointField.FLOAT32: "f4", PointField.FLOAT64: "f8", PointField.UINT32: "u4", PointField.INT32: "i4", PointField.UINT8: "u1"}


def points_to_cloud(points: np.ndarray, colors: np.ndarray, stamp, frame_id: str = BASE_FRAME) -> PointCloud2:
    """points (N, 3) metres, colors (N, 3) in [0, 1] -> PointCloud2 (height 1, width N)."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    rgb8 = (np.clip(np.asarray(colors, dtype=np.float32).reshape(-1, 3), 0, 1) * 255 + 0.5).astype(np.uint32)
    data = np.empty(len(points), dtype=_DTYPE)
    data["x"], data["y"], data["z"] = points[:, 0], points[:, 1], points[:, 2]
    data["rgb"] = (rgb8[:, 0] << 16) | (rgb8[:, 1] << 8) | rgb8[:, 2]
    msg = PointCloud2()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = 1, len(points)
    msg.fields = [
        PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1),
        PointField(name="y", offset=4, datatype=PointField.FLOAT32, count=1),
        PointField(name="z", offset=8, datatype=PointField.FLOAT32, count=1),
        PointField(name="rgb", offset=12, datatype=PointField.FLOAT32, count=1),
    ]
    msg.is_bigendian = False
    msg.point_step = _DTYPE.itemsize
    msg.row_step = msg.point_step * len(points)
    msg.is_dense = True
    msg.data = data.tobytes()
    return msg


def cloud_to_points(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray | None]:
    """PointCloud2 with float x, y, z (and optionally rgb/rgba packed) -> (points (N, 3) float32,
    colors (N, 3) float32 in [0, 1] or None). Points with a NaN coordinate are dropped."""
    fields = {f.name: f for f in msg.fields}
    if not all(k in fields for k in "xyz"):
        raise ValueError(f"PointCloud2 has no x, y, z fields: {sorted(fields)}")
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name in ("x", "y", "z", "rgb", "rgba"):
        if name in fields:
            f = fields[name]
            kind = "u4" if name in ("rgb", "rgba") else _FIELD_DTYPES.get(f.datatype)
            if kind is None:
                raise ValueError(f"PointCloud2 field {name}: unsupported datatype {f.datatype}")
            names.append(name)
            formats.append(order + kind)
            offsets.append(f.offset)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    n = msg.width * msg.height
    raw = bytes(msg.data) if not isinstance(msg.data, (bytes, memoryview)) else msg.data
    if len(raw) < n * msg.point_step:
        raise ValueError(f"PointCloud2 of {n} points has only {len(raw)} bytes")
    if msg.row_step != msg.width * msg.point_step and msg.height > 1:
        rows = np.frombuffer(raw, np.uint8)[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)[:, : msg.width * msg.point_step]
        raw = np.ascontiguousarray(rows).tobytes()
    data = np.frombuffer(raw, dtype=dtype, count=n)
    points = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float32)
    colors = None
    key = "rgb" if "rgb" in names else ("rgba" if "rgba" in names else None)
    if key is not None:
        packed = data[key].astype(np.uint32)
        colors = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.float32) / 255
    keep = np.all(np.isfinite(points), axis=1)
    return points[keep], (colors[keep] if colors is not None else None)

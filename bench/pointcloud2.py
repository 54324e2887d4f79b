"""PointCloud2 decode/encode benchmark: msg_adapters vs ros2_numpy vs a plain copy of the bytes.

Decode: three 640x576 clouds (368,640 points each; x, y, z float32 + 4 bytes of padding,
point_step 16, as a Femto Bolt driver publishes) to contiguous (N, 3) float32 arrays.
Encode: a 100,000-point cloud with float32 ``affordance`` and uint8 ``mask`` fields into a
PointCloud2. The memory floor is ``np.frombuffer(msg.data).copy()`` of the same bytes.

ros2_numpy can only encode x, y, z plus ``rgb``/``intensity``, so its encode is timed with the
affordance score carried in ``rgb`` (16 bytes a point against our 17). Note that it writes all
x, y, z bytes first and the rgb bytes after them instead of interleaving them per point, so its
message does not decode back to the input; it is timed for reference only.

Run with ``make bench`` (which sets the ROS environment). The last line is JSON.
"""

from __future__ import annotations

import array
import json
import logging
import statistics
import time
from collections.abc import Callable

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from msg_adapters.point_cloud2 import cloud_to_xyz, create_cloud, read_field

WIDTH, HEIGHT, CAMERAS, ENCODE_POINTS, REPEATS = 640, 576, 3, 100_000, 15


def femto_cloud(seed: int) -> PointCloud2:
    rng = np.random.default_rng(seed)
    raw = np.zeros((HEIGHT * WIDTH, 4), dtype="<f4")
    raw[:, :3] = rng.normal(size=(HEIGHT * WIDTH, 3))
    raw[rng.random(HEIGHT * WIDTH) < 0.1, :3] = np.nan  # invalid depth pixels
    msg = PointCloud2(height=HEIGHT, width=WIDTH, point_step=16, row_step=16 * WIDTH)
    msg.fields = [
        PointField(name=c, offset=4 * i, datatype=PointField.FLOAT32, count=1)
        for i, c in enumerate("xyz")
    ]
    msg.data = array.array("B", raw.tobytes())
    return msg


def median_ms(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    import ros2_numpy.point_cloud2 as r2n

    logging.getLogger(r2n.__name__).setLevel(logging.ERROR)  # it warns on every call

    clouds = [femto_cloud(i) for i in range(CAMERAS)]
    for msg in clouds:  # same values from every decoder
        ours = cloud_to_xyz(msg, copy=True)
        theirs = np.ascontiguousarray(r2n.point_cloud2_to_array(msg)["xyz"])
        np.testing.assert_array_equal(ours, theirs)

    decode_copy = median_ms(lambda: [np.frombuffer(m.data, np.uint8).copy() for m in clouds])
    decode_ours = median_ms(lambda: [cloud_to_xyz(m, copy=True) for m in clouds])
    decode_view = median_ms(lambda: [cloud_to_xyz(m) for m in clouds])
    decode_r2n = median_ms(
        lambda: [np.ascontiguousarray(r2n.point_cloud2_to_array(m)["xyz"]) for m in clouds]
    )
    decode_filtered = median_ms(lambda: [cloud_to_xyz(m, remove_nonfinite=True) for m in clouds])

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(ENCODE_POINTS, 3)).astype(np.float32)
    score = rng.random(ENCODE_POINTS).astype(np.float32)
    mask = (score > 0.5).astype(np.uint8)
    msg = create_cloud(pts, fields={"affordance": score, "mask": mask})
    np.testing.assert_array_equal(read_field(msg, "affordance"), score)
    encode_ours = median_ms(lambda: create_cloud(pts, fields={"affordance": score, "mask": mask}))
    r2n_input = {"xyz": pts, "rgb": score.view(np.uint32)}
    encode_r2n = median_ms(lambda: r2n.dict_to_point_cloud2(r2n_input))
    encode_copy = median_ms(lambda: np.frombuffer(msg.data, np.uint8).copy())

    rows = [
        ("decode 3 x 368,640 pts -> (N, 3)", "plain copy of bytes", decode_copy),
        ("", "msg_adapters (contiguous)", decode_ours),
        ("", "msg_adapters (zero-copy view)", decode_view),
        ("", "msg_adapters (drop NaN)", decode_filtered),
        ("", "ros2_numpy (+ contiguous)", decode_r2n),
        ("encode 100,000 pts + affordance, mask", "plain copy of bytes", encode_copy),
        ("", "msg_adapters", encode_ours),
        ("", "ros2_numpy (xyz + rgb)", encode_r2n),
    ]
    print(f"{'case':40s} {'method':32s} {'median ms':>10s}")
    for case, method, ms in rows:
        print(f"{case:40s} {method:32s} {ms:10.2f}")
    result = {
        "decode_ms": round(decode_ours, 3),
        "decode_vs_copy": round(decode_ours / decode_copy, 3),
        "decode_vs_ros2_numpy": round(decode_ours / decode_r2n, 3),
        "encode_ms": round(encode_ours, 3),
        "encode_vs_ros2_numpy": round(encode_ours / encode_r2n, 3),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()

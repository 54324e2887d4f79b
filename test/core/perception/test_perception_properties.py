"""Property: whatever the input, process returns a result; only documented failures occur."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from voxafford_core.perception import (
    Calibration,
    CameraExtrinsics,
    PerceptionConfig,
    PerceptionPipeline,
    PerceptionResult,
)

BASE = "panda_link0"
PIPELINE = PerceptionPipeline(
    PerceptionConfig(cluster_min_points=3),
    Calibration(BASE, [CameraExtrinsics("cam", "cam_optical", np.eye(4))]),
)

values = st.sampled_from([0.0, 0.3, -0.2, 0.5, np.nan, np.inf, -np.inf, 1e30, -1e-30, 0.55])


@st.composite
def clouds(draw: st.DrawFn) -> object:
    kind = draw(st.sampled_from(["points", "organised", "wrong_shape", "dtype", "object"]))
    n = draw(st.integers(0, 300))
    if kind == "object":
        return draw(st.sampled_from([None, "cloud", 3, [1, 2], {"x": 1}, [[1, 2, 3], [4, 5]]]))
    if kind == "wrong_shape":
        shape = draw(st.sampled_from([(n,), (n, 2), (n, 4), (2, n, 2), (1, 1, 1, 3)]))
        return np.zeros(shape, dtype=np.float32)
    if kind == "dtype":
        dtype = draw(st.sampled_from([np.bool_, np.complex64, np.int16, np.float16, np.uint8]))
        return np.ones((n, 3)).astype(dtype)
    base = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).uniform(
        [0.2, -0.45, -0.05], [0.85, 0.45, 0.45], (n, 3)
    )
    special = draw(
        st.lists(st.tuples(st.integers(0, max(n - 1, 0)), st.integers(0, 2), values), max_size=20)
    )
    for i, j, v in special:
        if n:
            base[i, j] = v
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    arr = base.astype(dtype)
    return arr.reshape(1, n, 3) if kind == "organised" else arr


frames = st.sampled_from([BASE, "cam_optical", "unknown", ""]) | st.integers(0, 3)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.dictionaries(frames, clouds(), max_size=3),
    stamps=st.none()
    | st.dictionaries(frames, st.integers(-(2**62), 2**62) | st.floats(), max_size=3),
    now=st.none() | st.integers(0, 2**62),
)
def test_process_never_raises(data: dict, stamps: dict | None, now: int | None) -> None:
    result = PIPELINE.process(data, stamps_ns=stamps, now_ns=now)
    assert isinstance(result, PerceptionResult)
    assert isinstance(result.message, str) and result.message
    if result.success:
        assert result.object_points.ndim == 2 and result.object_points.shape[1] == 3
        assert np.isfinite(result.object_points).all()
        assert 0 <= result.object_index < len(result.clusters)
    else:
        assert result.object_index == -1 and len(result.object_points) == 0

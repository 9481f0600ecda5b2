"""FrameAnalysis life cycle, ArrayFrames and the metric classes over a fake multi-frame source."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sootdem_cli.analysis import morphology as morph
from sootdem_cli.analysis.base import ArrayFrames, FrameAnalysis, Results, frame_indices
from sootdem_cli.analysis.metrics import (
    METRICS,
    BoundingBox,
    Convexity2D,
    Convexity3D,
    Coordination,
    FractalDimension,
    NeckCount,
    RadiusOfGyration,
    analyze_frames,
    count_necks,
)

R = 14e-9


class FakeTrajectory:
    """A chain of 5 primaries stretching frame by frame; necks break one per frame (fill rows -1)."""

    def __init__(self, n_frames=5, n=5):
        self.n_frames = n_frames
        self.times = 1e-9 * np.arange(n_frames)
        self.n = n
        self.reads = []

    def frame(self, k):
        self.reads.append(k)
        spacing = 2 * R * (1 + 0.1 * k)
        x = np.zeros((self.n, 3))
        x[:, 0] = spacing * np.arange(self.n)
        necks = np.full((self.n - 1, 2), -1, dtype=np.int64)
        alive = max(self.n - 1 - k, 0)
        necks[:alive, 0] = np.arange(alive)
        necks[:alive, 1] = np.arange(alive) + 1
        return {"positions": x, "radius": np.full(self.n, R), "necks": necks}


class Recorder(FrameAnalysis):
    def _prepare(self):
        self.calls = ["prepare"]

    def _single_frame(self, frame):
        self.calls.append(("frame", self._index, self._frame_index, frame["positions"].shape[0]))

    def _conclude(self):
        self.calls.append("conclude")
        self.results.count = len(self.calls) - 2


def test_run_calls_hooks_in_order():
    src = FakeTrajectory()
    a = Recorder(src).run()
    assert a.calls[0] == "prepare" and a.calls[-1] == "conclude"
    assert [c[2] for c in a.calls[1:-1]] == [0, 1, 2, 3, 4]
    assert [c[1] for c in a.calls[1:-1]] == [0, 1, 2, 3, 4]
    assert a.results.count == 5
    assert a.frames.tolist() == [0, 1, 2, 3, 4]
    assert a.times == pytest.approx(src.times)
    assert a.n_frames == 5


def test_run_frame_selection():
    src = FakeTrajectory()
    assert Recorder(src).run(start=1, stop=5, step=2).frames.tolist() == [1, 3]
    assert Recorder(src).run(step=-1).frames.tolist() == [4, 3, 2, 1, 0]
    a = Recorder(src).run(frames=[4, 0, -2])
    assert a.frames.tolist() == [4, 0, 3]
    assert a.times == pytest.approx(src.times[[4, 0, 3]])
    with pytest.raises(ValueError):
        Recorder(src).run(start=1, frames=[0])
    with pytest.raises(IndexError):
        Recorder(src).run(frames=[5])
    assert frame_indices(3, stop=0).size == 0


def test_base_needs_single_frame_and_a_source():
    with pytest.raises(NotImplementedError):
        FrameAnalysis(FakeTrajectory()).run()
    with pytest.raises(TypeError):
        FrameAnalysis(object())


def test_results_attribute_access():
    r = Results(a=1)
    r.b = 2
    assert r["b"] == 2 and r.a == 1
    assert "b" in dir(r)
    with pytest.raises(AttributeError):
        r.missing
    del r.a
    assert "a" not in r


def test_rerun_replaces_results():
    src = FakeTrajectory()
    a = RadiusOfGyration(src).run()
    assert a.results.rg_centres.shape == (5,)
    a.run(frames=[2])
    assert a.results.rg_centres.shape == (1,)


def test_array_frames_is_one_read_only_frame():
    x = np.zeros((2, 3))
    x[1, 0] = 2 * R
    src = ArrayFrames(x, R, necks=[[0, 1]], time=3.0)
    assert src.n_frames == 1 and len(src) == 1
    assert src.times.tolist() == [3.0]
    fr = src.frame(0)
    assert fr["radius"].tolist() == [R, R]
    assert fr["necks"].tolist() == [[0, 1]]
    with pytest.raises(ValueError):
        fr["positions"][0, 0] = 1.0
    x[0, 0] = 5.0  # the source copied its input
    assert src.frame(-1)["positions"][0, 0] == 0.0
    with pytest.raises(IndexError):
        src.frame(1)
    with pytest.raises(ValueError):
        ArrayFrames(np.zeros((2, 2)), R)


def test_metrics_over_frames_match_morphology():
    src = FakeTrajectory()
    rg = RadiusOfGyration(src).run().results
    coord = Coordination(src).run().results
    df = FractalDimension(src, k0=1.0).run().results
    c3 = Convexity3D(src).run().results
    c2 = Convexity2D(src).run().results
    bb = BoundingBox(src).run().results
    for k in range(5):
        fr = src.frame(k)
        x, r = fr["positions"], fr["radius"]
        assert rg.rg_centres[k] == pytest.approx(morph.radius_of_gyration(x))
        assert rg.rg_spheres[k] == pytest.approx(morph.radius_of_gyration(x, r, "spheres"))
        assert df.df[k] == pytest.approx(morph.fractal_dimension(5, rg.rg_centres[k], R, 1.0))
        assert c3.convexity_3d[k] == pytest.approx(morph.convexity_3d(x, r))
        assert c2.convexity_2d_yz[k] == pytest.approx(1.0)
        assert bb.bbox_max[k] == pytest.approx(x.max(axis=0) + R)
    assert df.n.tolist() == [5] * 5 and df.k0.tolist() == [1.0] * 5
    # Frame 0 is a touching chain (2 (N-1) / N); from frame 1 on the gaps (0.2 r, 0.4 r...) exceed r / 10.
    assert coord.coordination.tolist() == pytest.approx([1.6, 0.0, 0.0, 0.0, 0.0])
    assert coord.coordination_gap == pytest.approx([R / 10] * 5)
    assert bb.bbox_min.shape == (5, 3)


def test_neck_count_fraction_of_first_frame():
    src = FakeTrajectory()
    res = NeckCount(src).run(start=2).results
    assert res.n_necks.tolist() == [2, 1, 0]
    assert res.neck_fraction == pytest.approx([0.5, 0.25, 0.0])
    assert NeckCount(src, n_initial=2).run(frames=[2]).results.neck_fraction.tolist() == [1.0]
    assert count_necks([[0, 1], [-1, -1], [2, -1]]) == 1
    assert count_necks(None) == 0


def test_metric_keys_are_unique():
    keys = [k for cls in METRICS for k in cls.keys]
    assert len(keys) == len(set(keys))


def test_analyze_frames_rows():
    src = FakeTrajectory()
    rows = analyze_frames(src, k0=1.3, frames=[0, 3])
    assert [r["frame"] for r in rows] == [0, 3]
    assert rows[1]["time"] == pytest.approx(3e-9)
    expected = {
        "n", "rg_centres", "rg_spheres", "df", "k0", "coordination", "coordination_gap", "n_necks",
        "neck_fraction", "convexity_3d", "convexity_2d_xy", "convexity_2d_xz", "convexity_2d_yz",
        "convexity_2d_mean", "bbox_min", "bbox_max", "bbox_extent", "frame", "time",
    }
    assert set(rows[0]) == expected
    assert rows[0]["n_necks"] == 4 and rows[1]["neck_fraction"] == pytest.approx(0.25)
    assert rows[0]["coordination"] == pytest.approx(1.6)
    assert isinstance(rows[0]["bbox_min"], list)
    json.dumps(rows)  # plain Python values only
    # A fixed gap is passed through to the coordination metric.
    assert analyze_frames(src, gap=0.5 * R, frames=[1])[0]["coordination"] == pytest.approx(1.6)
    assert len(analyze_frames(src)) == 5


def test_analyze_plain_aggregate():
    g = np.array([-2.0, 0.0, 2.0]) * R
    cube = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    (row,) = analyze_frames(ArrayFrames(cube, R))
    assert row["n"] == 27
    assert row["rg_centres"] == pytest.approx(2 * np.sqrt(2) * R)
    assert row["coordination"] == pytest.approx(4.0)
    assert row["convexity_3d"] == pytest.approx(36 * np.pi / (160 + 40 * np.pi / 3))
    assert row["neck_fraction"] == 0.0 and row["n_necks"] == 0  # no necks: 0, not NaN

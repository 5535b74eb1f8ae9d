"""Motion-aware propagation (klane.app.motion): a labelled frame's lanes moved into the next frame by the ego
motion, ends that ran out of the view carried to its edge, and the drift warning when lanes sit off the paint."""

from __future__ import annotations

import numpy as np
import pytest

from klane.app import motion
from klane.app.state import AppState
from klane.io.poses import poses_path
from tests.app.drive_tree import SEQ, build_drive, lanes_in_frame, pose, ts_of
from tests.app.test_api import client_for


def _y_at(lane, x: float) -> float:
    lane = np.asarray(lane)
    lane = lane[np.argsort(lane[:, 0])]
    return float(np.interp(x, lane[:, 0], lane[:, 1]))


def test_clip_cuts_at_the_bounds_and_keeps_the_longest_run():
    pts = np.array([[-3.0, 0.0], [10.0, 1.0], [50.0, 2.0]])
    got = motion._clip_x(pts, 0.0, 46.08)
    assert got[0, 0] == pytest.approx(0.0) and got[-1, 0] == pytest.approx(46.08)
    assert got[0, 1] == pytest.approx(3 / 13) and len(got) == 3
    back = motion._clip_x(pts[::-1], 0.0, 46.08)  # drawn far to near: the same cut
    np.testing.assert_allclose(back[::-1], got)
    assert len(motion._clip_x(np.array([[-5.0, 0.0], [-1.0, 0.0]]), 0.0, 46.08)) == 0


def test_extend_follows_the_end_segment():
    """The end point moves along the end segment to the edge: no vertex is added a metre short of it (the lane's end
    would then be two vertices to drag)."""
    pts = np.array([[10.0, 0.0], [25.0, 1.5], [40.0, 3.0]])
    got = motion._extend(pts, 46.0, at_end=True)
    np.testing.assert_allclose(got, [[10.0, 0.0], [25.0, 1.5], [46.0, 3.6]])
    np.testing.assert_allclose(motion._extend(pts, 0.0, at_end=False), [[0.0, -1.0], [25.0, 1.5], [40.0, 3.0]])
    np.testing.assert_allclose(motion._extend(pts, 0.0, at_end=True), pts)  # the end runs away from x = 0


def test_lanes_keep_their_place_on_the_road(tmp_path):
    root = build_drive(tmp_path / "KLane")
    state = AppState(root)
    r0, r1 = state.record(ts_of(0)), state.record(ts_of(1))
    seen = lanes_in_frame(pose(0))
    through = motion._clip_x(seen[2], 0.3, 45.9)  # as labelled: across the whole view
    ending = motion._clip_x(seen[3], 5.0, 30.0)  # a line that ends 30 m ahead (on the road, not the view)
    lanes, moved = motion.carry_lanes(state, r1, r0, {"2": through.tolist(), "3": ending.tolist()})
    assert moved["source"] == "sim"
    truth = lanes_in_frame(pose(1))
    for k in ("2", "3"):
        for x in (4.0, 15.0, 25.0):
            assert _y_at(lanes[k], x) == pytest.approx(_y_at(truth[int(k)], x), abs=0.01)
    two = np.asarray(lanes["2"])
    assert two[:, 0].max() == pytest.approx(46.08, abs=0.01)  # ran out of view: carried on to the far edge
    assert two[:, 0].min() == pytest.approx(0.0, abs=0.01)  # its near end passed behind the car: cut at 0 m
    three = np.asarray(lanes["3"])
    assert three[:, 0].max() == pytest.approx(30.0 - 1.5, abs=0.05)  # ends where the road's line ends
    assert three[:, 0].min() == pytest.approx(5.0 - 1.5, abs=0.05)


def test_a_lane_that_bends_out_of_the_side_is_cut_there(tmp_path):
    """A lane on a bend that runs out of the view's side near the far edge: carried on to the far edge along its
    end segment it would end 0.1 m outside the ROI, which the label's save refuses; it is cut at the side."""
    root = build_drive(tmp_path / "KLane")
    state = AppState(root)
    bend = [[0.5, 0.0], [30.0, 5.0], [45.9, 11.45]]
    lanes, _ = motion.carry_lanes(state, state.record(ts_of(1)), state.record(ts_of(0)), {"2": bend})
    got = np.asarray(lanes["2"])
    assert np.abs(got[:, 1]).max() <= 11.52 and got[:, 1].max() > 11.4
    assert got[:, 0].max() > 44.0


def test_a_lane_that_leaves_the_side_and_comes_back_keeps_its_longer_run():
    """Cut at the view's sides (the columns swapped), a lane that runs out of the side at 23 m and back in at 35 m
    keeps the 23 m beside the car, not the 11 m that run most across the view."""
    pts = np.array([[0.0, 10.0], [20.0, 11.0], [30.0, 12.5], [38.0, 11.0], [46.0, 8.0]])
    got = motion._clip_x(pts[:, ::-1], -11.499, 11.499)[:, ::-1]
    assert got[0, 0] == pytest.approx(0.0) and got[-1, 0] == pytest.approx(20.0 + 10.0 * 0.499 / 1.5, abs=0.01)


def test_without_ego_motion_lanes_come_as_they_are(tmp_path):
    root = build_drive(tmp_path / "KLane", poses=False)
    state = AppState(root)
    lanes = {"1": [[1.0, 2.0], [40.0, 2.0]]}
    assert motion.carry_lanes(state, state.record(ts_of(1)), state.record(ts_of(0)), lanes) == (lanes, None)


@pytest.mark.slow  # ~0.5 s each
@pytest.mark.parametrize("with_poses", [True, False])
def test_start_from_the_previous_frame_moves_the_lanes_or_warns(tmp_path, with_poses):
    root = build_drive(tmp_path / "KLane", labelled=(0,))
    if not with_poses:
        poses_path(root, SEQ).unlink()
    body = client_for(root).get(f"/api/frames/{ts_of(1)}/start", params={"source": "previous"}).json()
    assert body["from_ts"] == ts_of(0) and sorted(body["polylines"]) == ["1", "2", "3", "4"]
    truth = lanes_in_frame(pose(1))
    err = max(abs(_y_at(body["polylines"][k], 20.0) - _y_at(truth[int(k)], 20.0)) for k in body["polylines"])
    if with_poses:
        assert body["ego_motion"]["source"] == "sim"
        assert err < 0.1 and body["drift"] == {}  # within the label cell (16 cm) the lanes were fitted to
        assert all(np.asarray(p)[:, 0].max() > 45.5 for p in body["polylines"].values())
    else:  # copied in sensor coordinates: 0.3 m off the paint, which the warning names lane by lane
        assert body["ego_motion"] is None and err > 0.2
        assert sorted(body["drift"]) == ["1", "2", "3", "4"]
        assert all(-0.45 < v < -0.2 for v in body["drift"].values())  # the paint is right of the lanes

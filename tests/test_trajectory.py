"""Trajectories: TUM files, and evaluate-trajectory's measures against evo's on the same files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from radarmap import DataError
from radarmap.cli import main
from radarmap.se2 import compose, inverse, se2_exp
from radarmap.trajectory import Trajectory, TrajectoryRecorder, associate, read_tum, reference_pose, write_tum
from radarmap.trajectory_metrics import LENGTH_TOLERANCE, align, evaluate_trajectory


def _drive(n: int = 400, seed: int = 0) -> tuple[Trajectory, Trajectory]:
    """A reference drive (straights, turns, a stop) and an estimate with drift and noise, 4 Hz."""
    rng = np.random.default_rng(seed)
    twists = np.zeros((n, 3))
    twists[:, 0] = 2.4
    twists[60:90, 2] = np.pi / 2 / 30          # four quarter turns
    twists[150:180, 2] = np.pi / 2 / 30
    twists[240:270, 2] = -np.pi / 2 / 30
    twists[300:330, 2] = np.pi / 2 / 30
    twists[200:215] = 0.0                      # standing still: repeated path lengths
    reference, estimate = [np.zeros(3)], [np.zeros(3)]
    for twist in twists[1:]:
        reference.append(compose(reference[-1], se2_exp(twist)))
        noisy = twist * np.array([1.01, 1.0, 1.0]) + rng.normal(0, [0.02, 0.01, 0.002])
        estimate.append(compose(estimate[-1], se2_exp(noisy)))
    times = 1.6e9 + 0.25 * np.arange(n)
    jitter = rng.uniform(-0.004, 0.004, n)      # the estimate stamped slightly off
    return Trajectory(times + jitter, np.array(estimate)), Trajectory(times, np.array(reference))


def test_tum_roundtrip_and_bad_files(tmp_path):
    estimate, _ = _drive(50)
    path = write_tum(tmp_path / "t.tum", estimate)
    back = read_tum(path)
    np.testing.assert_allclose(back.timestamps_s, estimate.timestamps_s, atol=1e-6)
    np.testing.assert_allclose(back.poses[:, :2], estimate.poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(back.poses[:, 2] - estimate.poses[:, 2]), 1.0, atol=1e-15)
    cases = {
        "1 2 3\n": "expected 8 numbers",
        "1 2 3 0 0 0 0 x\n": "expected 8 numbers",
        "1 2 3 0 0 0 nan 1\n": "not finite",
        "1 2 3 0 0 0 0 2\n": "norm",
        "1 0 0 0 0.2 0 0 0.9798\n": "tilted",
        "1 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n": "timestamp 1.0 appears twice",
        "# only a comment\n": "no pose",
    }
    for text, message in cases.items():
        bad = tmp_path / "bad.tum"
        bad.write_text(text)
        with pytest.raises(DataError, match=message):
            read_tum(bad)
    with pytest.raises(DataError, match="no such trajectory file"):
        read_tum(tmp_path / "absent.tum")


def test_reference_pose_is_mid_revolution():
    times = np.arange(0, 250_000, 625, dtype=np.int64)[:400] + 10_000_000
    poses = np.column_stack([np.linspace(0.0, 2.0, 400), np.zeros(400), np.zeros(400)])
    t, pose = reference_pose(times, poses, int(times[0]))
    middle_us = (times[0] + times[-1]) // 2                  # to the microsecond
    assert t == middle_us * 1e-6
    assert pose[0] == pytest.approx(2.0 * (middle_us - times[0]) / (times[-1] - times[0]), abs=1e-12)
    t, pose = reference_pose(None, np.zeros((4, 3)) + [1.0, 2.0, 0.5], 5_000_000)
    assert t == 5.0 and list(pose) == [1.0, 2.0, 0.5]


def test_recorder_keeps_time_order_and_restores():
    recorder = TrajectoryRecorder()
    for t in (1.0, 3.0, 2.0, 3.0):
        recorder.add(t, np.array([t, 0.0, 0.0]))
    trajectory = recorder.trajectory()
    assert list(trajectory.timestamps_s) == [1.0, 2.0, 3.0] and len(trajectory) == 3
    again = TrajectoryRecorder()
    again.restore(recorder.state())
    np.testing.assert_array_equal(again.trajectory().poses, trajectory.poses)


def test_alignment_recovers_a_rigid_motion():
    _, reference = _drive(120)
    motion = np.array([3.0, -7.0, 2.5])
    moved = compose(motion, reference.poses)
    # the motion that maps the moved positions back is the inverse of the one applied
    np.testing.assert_allclose(align(moved[:, :2], reference.poses[:, :2]), inverse(motion), atol=1e-9)


def test_association_pairs_nearest_in_time_once():
    estimate = Trajectory(np.array([0.0, 1.0, 1.004, 2.5]), np.zeros((4, 3)))
    reference = Trajectory(np.array([0.003, 1.002, 2.0, 3.0]), np.zeros((4, 3)))
    est, ref = associate(estimate, reference, 0.01)
    assert list(est) == [0, 1] and list(ref) == [0, 1]


def _evo_trajectories(est_path, ref_path):
    from evo.core import sync
    from evo.tools import file_interface
    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    return sync.associate_trajectories(ref, est, max_diff=0.01)


def test_evaluate_trajectory_equals_evo(tmp_path):
    pytest.importorskip("evo")
    import copy

    from evo.core import metrics
    from evo.core.units import Unit

    estimate, reference = _drive()
    est_path, ref_path = write_tum(tmp_path / "est.tum", estimate), write_tum(tmp_path / "ref.tum", reference)
    lengths = (10.0, 50.0, 100.0, 300.0)
    ours = evaluate_trajectory(read_tum(est_path), read_tum(ref_path), lengths_m=lengths)
    ref, est = _evo_trajectories(est_path, ref_path)
    assert ours["matched_poses"] == ref.num_poses == 400

    def evo_rpe(relation, **kw):
        metric = metrics.RPE(relation, **kw)
        metric.process_data((ref, est))
        return np.asarray(metric.error)

    for relation, key in ((metrics.PoseRelation.translation_part, "translation_m"),
                          (metrics.PoseRelation.rotation_angle_deg, "rotation_deg")):
        errors = evo_rpe(relation, delta=1, delta_unit=Unit.frames)
        summary = ours["rpe_per_frame"][key]
        for name, value in (("mean", errors.mean()), ("rmse", np.sqrt(np.mean(errors**2))),
                            ("median", np.median(errors)), ("max", errors.max())):
            assert summary[name] == pytest.approx(value, abs=1e-9, rel=1e-9), (key, name)

    aligned = copy.deepcopy(est)
    aligned.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, aligned))
    ate = np.asarray(ape.error)
    assert ours["ate"]["translation_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(ate**2)), abs=1e-9)
    assert ours["ate"]["translation_m"]["max"] == pytest.approx(ate.max(), abs=1e-9)

    all_t, all_r = [], []
    for length in lengths:
        kw = dict(delta=length, delta_unit=Unit.meters, all_pairs=True, pairs_from_reference=True,
                  rel_delta_tol=LENGTH_TOLERANCE)
        t = 100.0 * evo_rpe(metrics.PoseRelation.translation_part, **kw) / length
        r = 100.0 * evo_rpe(metrics.PoseRelation.rotation_angle_deg, **kw) / length
        row = ours["drift"]["per_length"][f"{length:g}"]
        assert row["pairs"] == t.size > 0
        assert row["translation_pct"] == pytest.approx(t.mean(), abs=1e-9)
        assert row["rotation_deg_per_100m"] == pytest.approx(r.mean(), abs=1e-9)
        all_t.append(t)
        all_r.append(r)
    assert ours["drift"]["translation_pct"] == pytest.approx(np.concatenate(all_t).mean(), abs=1e-9)
    assert ours["drift"]["rotation_deg_per_100m"] == pytest.approx(np.concatenate(all_r).mean(), abs=1e-9)
    # the simulated estimate has a 1 % forward scale error: the drift says so
    assert 0.5 < ours["drift"]["translation_pct"] < 3.0


def test_evaluate_trajectory_command(tmp_path, capsys):
    estimate, reference = _drive(200)
    est_path, ref_path = write_tum(tmp_path / "est.tum", estimate), write_tum(tmp_path / "ref.tum", reference)
    assert main(["evaluate-trajectory", str(est_path), str(ref_path), "--json", "--lengths", "10,50"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["drift"]["lengths_m"] == [10.0, 50.0] and result["matched_poses"] == 200
    # a length given twice counts once
    assert main(["evaluate-trajectory", str(est_path), str(ref_path), "--json", "--lengths", "10,10,50"]) == 0
    assert json.loads(capsys.readouterr().out)["drift"] == result["drift"]
    assert main(["evaluate-trajectory", str(est_path), str(ref_path)]) == 0
    table = capsys.readouterr().out
    assert "RPE per frame" in table and "drift" in table
    assert main(["evaluate-trajectory", str(est_path), str(ref_path), "--lengths", "ten"]) == 1
    assert "--lengths" in capsys.readouterr().err
    far = Trajectory(estimate.timestamps_s + 100.0, estimate.poses)
    write_tum(tmp_path / "far.tum", far)
    assert main(["evaluate-trajectory", str(tmp_path / "far.tum"), str(ref_path)]) == 1
    assert "same clock" in capsys.readouterr().err
    assert not math.isnan(result["ate"]["translation_m"]["rmse"])


def test_a_tum_file_with_a_byte_order_mark_reads(tmp_path):
    """Some editors write one; its first line was then neither a comment nor a pose."""
    path = tmp_path / "bom.tum"
    path.write_text("# t x y z qx qy qz qw\n1 2 3 0 0 0 0 1\n2 3 4 0 0 0 0 1\n", encoding="utf-8-sig")
    back = read_tum(path)
    np.testing.assert_array_equal(back.timestamps_s, [1.0, 2.0])
    np.testing.assert_array_equal(back.poses, [[2.0, 3.0, 0.0], [3.0, 4.0, 0.0]])


def test_lengths_that_print_alike_keep_a_drift_row_each():
    """The rows were named with 6 significant digits: 1234561 and 1234562 m shared one, and
    50 and 50.0000001 m too."""
    estimate, reference = _drive(200)
    for lengths, keys in [((50.0, 50.0000001), ["50", "50.0000001"]),
                          ((1234561.0, 1234562.0, 10.0), ["1234561.0", "1234562.0", "10"])]:
        drift = evaluate_trajectory(estimate, reference, lengths_m=lengths)["drift"]
        assert list(drift["per_length"]) == keys
        assert [float(k) for k in drift["per_length"]] == list(lengths)


def test_a_trajectory_of_one_pose_is_said_so():
    """It was told its poses did not match in time (are both on the same clock?)."""
    estimate, reference = _drive(20)
    one = Trajectory(estimate.timestamps_s[:1], estimate.poses[:1])
    with pytest.raises(DataError, match="the estimate has 1 pose; at least two are needed"):
        evaluate_trajectory(one, reference)
    with pytest.raises(DataError, match="the reference has 1 pose; at least two are needed"):
        evaluate_trajectory(reference, Trajectory(reference.timestamps_s[:1], reference.poses[:1]))


def test_the_recorder_counts_the_poses_it_leaves_out_at_a_repeated_time():
    """They were dropped from trajectory.tum without a count (run.json: scans.repeated_times)."""
    recorder = TrajectoryRecorder()
    for t, x in [(2.0, 0.0), (1.0, 1.0), (2.0, 2.0), (2.0, 3.0), (3.0, 4.0)]:
        recorder.add(t, np.array([x, 0.0, 0.0]))
    assert recorder.repeated_times == 2
    kept = recorder.trajectory()
    np.testing.assert_array_equal(kept.timestamps_s, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(kept.poses[:, 0], [1.0, 0.0, 4.0])
    assert TrajectoryRecorder().repeated_times == 0

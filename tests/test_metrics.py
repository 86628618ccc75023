"""engine.metrics against closed forms: static, sliding, lifted, sunk and transformed bodies."""

import importlib.util

import numpy as np
import pytest

from conftest import walking_motion
from engine import metrics
from engine import rotations as rot
from engine import skeleton as sk

T = 31  # frames
FEET = list(metrics.FOOT_JOINTS)  # L ankle, R ankle, L toe, R toe
H = np.array([0.08, 0.08, 0.04, 0.04])  # EgoEgo contact heights


def standing_joints(n_frames=T, speed_mps=0.0, lift_m=0.0, fps=30.0) -> np.ndarray:
    """(T, 24, 3) joints of the neutral body standing, its soles exactly on the floor
    (the foot joints snapped to their standing heights: the rest pose's right foot sits
    0.7 mm higher than the left), then lifted by `lift_m` and moved along x at `speed_mps`."""
    pose, trans = sk.rest_pose_upright(n_frames)
    joints = sk.joints_from_pose(pose, trans)
    joints[:, FEET, 2] = metrics.FOOT_STANDING_HEIGHT_M
    joints[..., 2] += lift_m
    joints[..., 0] += speed_mps * np.arange(n_frames)[:, None] / fps
    return joints


def test_a_static_body_scores_zero():
    j = standing_joints()
    assert metrics.mpjpe_m(j, j) == 0.0 and metrics.pa_mpjpe_m(j, j) < 1e-9
    assert metrics.foot_sliding_egoego(j) == 0.0
    assert metrics.planted_foot_displacement_mm(j) == 0.0
    assert metrics.air_ratio(j) == 0.0
    pen = metrics.ground_penetration(j)
    assert pen.frames_below == 0 and pen.max_depth_m < 1e-9 and pen.uniegomotion_fraction == 0.0
    # the rest pose as it is (not snapped) is on the floor too
    pose, trans = sk.rest_pose_upright(5)
    assert np.abs(metrics.foot_sole_heights_m(sk.joints_from_pose(pose, trans))).max() < 1e-3


def test_a_foot_sliding_in_contact_at_a_known_speed():
    v = 0.15  # m/s: 5 mm per frame at 30 fps
    j = standing_joints(speed_mps=v)
    step_mm = v / 30 * 1000
    # detected contacts (slower than 0.4 m/s, on the floor): every step of every foot joint is planted
    assert metrics.planted_foot_displacement_mm(j) == pytest.approx(step_mm)
    # EgoEgo, soles on the floor: weight 2 - 2^0 = 1, T-1 steps divided by T, x1000, mean of 4 joints
    assert metrics.foot_sliding_egoego(j, 30.0) == pytest.approx(step_mm * (T - 1) / T)
    # raw joint heights: ankles at ~9.2 cm are above 8 cm (not counted), toes at 3.6 cm weigh 2 - 2^0.9
    toe_weight = 2 - 2 ** (sk.SOLE_BELOW_TOE_M / 0.04)
    expected_raw = (2 * toe_weight * step_mm * (T - 1) / T) / 4
    assert metrics.foot_sliding_egoego(j, 30.0, sole_offset=False) == pytest.approx(expected_raw)


def test_egoego_weights_a_lifted_foot_by_its_height():
    v, lift = 0.15, 0.02
    j = standing_joints(speed_mps=v, lift_m=lift)
    weights = 2 - 2 ** (lift / H)  # ankles 2 - 2^0.25, toes 2 - 2^0.5
    expected = (v / 30 * 1000 * (T - 1) / T * weights).mean()
    assert metrics.foot_sliding_egoego(j) == pytest.approx(expected)
    assert metrics.foot_sliding_egoego(standing_joints(speed_mps=v, lift_m=0.09)) == 0.0  # above every H


def test_per_frame_metrics_keep_their_unit_at_other_frame_rates():
    v = 0.15
    j60 = standing_joints(n_frames=2 * T - 1, speed_mps=v, fps=60.0)
    assert metrics.planted_foot_displacement_mm(j60, fps=60.0) == pytest.approx(v / 30 * 1000)
    n = j60.shape[0]
    assert metrics.foot_sliding_egoego(j60, 60.0) == pytest.approx(v / 60 * 1000 * (n - 1) / n * 2)


def test_planted_displacement_with_given_contacts():
    j = standing_joints(speed_mps=0.15)
    contacts = np.zeros((T, 4))
    assert np.isnan(metrics.planted_foot_displacement_mm(j, contacts))  # nothing planted
    contacts[:10, 2] = 1  # left toe planted for frames 0..9: 9 steps
    assert metrics.planted_foot_steps_mm(j, contacts).shape == (9,)
    assert metrics.planted_foot_displacement_mm(j, contacts) == pytest.approx(5.0)
    with pytest.raises(ValueError, match=r"contacts must be \(T=31, 4\)"):
        metrics.planted_foot_displacement_mm(j, contacts[:, :2])


def test_air_ratio_of_a_lifted_body():
    assert metrics.air_ratio(standing_joints(lift_m=0.10)) == 1.0
    assert metrics.air_ratio(standing_joints(lift_m=0.03)) == 0.0  # 3 cm is not in the air (> 4 cm is)
    j = standing_joints()
    j[10:20, :, 2] += 0.10  # a 10-frame hop
    assert metrics.air_ratio(j) == pytest.approx(10 / T)
    assert metrics.airborne_frames(j)[10:20].all() and not metrics.airborne_frames(j)[:10].any()


def test_ground_penetration_of_a_sunk_body():
    pen = metrics.ground_penetration(standing_joints(lift_m=-0.03))
    assert pen.frames_below == T and pen.frame_fraction == 1.0
    assert pen.max_depth_m == pytest.approx(0.03)
    assert pen.uniegomotion_fraction == 0.0  # 3 cm is not below -4 cm
    assert metrics.ground_penetration(standing_joints(lift_m=-0.05)).uniegomotion_fraction == 1.0
    shallow = metrics.ground_penetration(standing_joints(lift_m=-0.005))
    assert shallow.frames_below == 0 and shallow.max_depth_m == pytest.approx(0.005)
    j = standing_joints()
    j[3, 10, 2] -= 0.05  # one frame, the left toe 5 cm down: its sole 5 cm below the floor
    pen = metrics.ground_penetration(j)
    assert pen.frames_below == 1 and pen.max_depth_m == pytest.approx(0.05) and pen.frames_below_uniegomotion == 1


def test_procrustes_removes_a_similarity_transform_mpjpe_does_not():
    pose, trans = walking_motion(20)
    gt = sk.joints_from_pose(pose.astype(np.float64), trans.astype(np.float64))  # (20, 24, 3)
    rng = np.random.default_rng(1)
    R = rot.axis_angle_to_matrix(rng.normal(0, 1.0, (20, 3)))  # a different transform every frame
    scale = rng.uniform(0.5, 2.0, (20, 1, 1))
    t = rng.normal(0, 1.0, (20, 1, 3))
    pred = scale * np.einsum("tik,tjk->tji", R, gt) + t
    assert metrics.pa_mpjpe_m(pred, gt) < 1e-9
    assert metrics.mpjpe_m(pred, gt) > 0.1
    shifted = gt + np.array([0.03, 0.04, 0.0])
    assert metrics.mpjpe_m(shifted, gt) == pytest.approx(0.05)
    assert metrics.pa_mpjpe_m(shifted, gt) < 1e-9
    hands_moved = gt.copy()
    hands_moved[:, 22:] += 1.0
    assert metrics.mpjpe_m(hands_moved, gt) == 0.0  # the 22 body joints only


def test_metrics_accept_batches():
    a, b = standing_joints(speed_mps=0.15), standing_joints(speed_mps=0.3, lift_m=0.1)
    batch = np.stack([a, b])  # (2, T, 24, 3)
    np.testing.assert_allclose(metrics.foot_sliding_egoego(batch), [metrics.foot_sliding_egoego(a), metrics.foot_sliding_egoego(b)])
    np.testing.assert_allclose(metrics.air_ratio(batch), [0.0, 1.0])
    assert metrics.mpjpe_m(batch, batch[::-1], per_frame=True).shape == (2, T)
    assert metrics.pa_mpjpe_m(batch, batch, per_frame=True).shape == (2, T)
    assert metrics.ground_penetration(batch).n_frames == 2 * T


def test_bad_shapes_say_what_was_expected():
    with pytest.raises(ValueError, match=r"mpjpe_m: joints must be \(\.\.\., T>=1, J>=22, 3\).*got shape \(5, 12, 3\)"):
        metrics.mpjpe_m(np.zeros((5, 12, 3)), np.zeros((5, 12, 3)))
    with pytest.raises(ValueError, match="different batch or frame counts"):
        metrics.mpjpe_m(np.zeros((5, 22, 3)), np.zeros((4, 22, 3)))


@pytest.mark.skipif(importlib.util.find_spec("engine.limits") is None, reason="engine.limits is not built yet")
def test_joint_limit_violation_ratio():
    from engine.limits import joint_limit_violations

    pose, _ = sk.rest_pose_upright(4)
    assert metrics.joint_limit_violation_ratio(pose) == 0.0
    wild = pose.copy()
    wild[:, 1:] = np.array([3.0, 0.0, 0.0])  # every joint turned 172 degrees about x
    ratio = metrics.joint_limit_violation_ratio(wild)
    assert ratio > 0 and ratio == pytest.approx(np.asarray(joint_limit_violations(wild)).mean())
    with pytest.raises(ValueError, match=r"pose_aa must be \(T, 24, 3\)"):
        metrics.joint_limit_violation_ratio(pose[:, :22])


# ----------------------------------------------------------------------------- evaluator latent space


def test_frechet_distance_of_a_set_with_itself_is_zero():
    x = np.random.default_rng(0).normal(size=(2000, 16))
    assert abs(metrics.frechet_distance(x, x)) < 1e-6
    assert abs(metrics.m_fid(x, x)) < 1e-6


def test_frechet_distance_of_two_gaussians_is_the_closed_form():
    rng = np.random.default_rng(1)
    d, n = 8, 200_000
    mu1, mu2 = rng.normal(size=d), rng.normal(size=d)
    var1, var2 = rng.uniform(0.2, 2.0, d), rng.uniform(0.2, 2.0, d)
    a = mu1 + np.sqrt(var1) * rng.normal(size=(n, d))
    b = mu2 + np.sqrt(var2) * rng.normal(size=(n, d))
    expected = ((mu1 - mu2) ** 2).sum() + (var1 + var2 - 2 * np.sqrt(var1 * var2)).sum()  # diagonal covariances
    assert metrics.frechet_distance(a, b) == pytest.approx(expected, rel=0.01)
    # scipy's sqrtm and the eigendecomposition give the same trace
    S_a, S_b = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    eig = metrics._trace_sqrt_product(S_a, S_b, use_scipy=False)
    assert eig == pytest.approx(np.sqrt(var1 * var2).sum(), rel=0.01)
    if importlib.util.find_spec("scipy") is not None:
        assert metrics._trace_sqrt_product(S_a, S_b, use_scipy=True) == pytest.approx(eig, rel=1e-9)


def test_m_fid_compares_directions_only():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(500, 6))
    scaled = x * rng.uniform(0.5, 3.0, (500, 1))  # every row rescaled: same directions
    assert metrics.m_fid(scaled, x) < 1e-9
    assert metrics.m_fid(x + 5.0, x) > 0.1


def test_sem_sim_of_identical_and_opposite_embeddings():
    x = np.random.default_rng(3).normal(size=(50, 256))
    assert metrics.sem_sim(x, x) == pytest.approx(1.0)
    assert metrics.sem_sim(-x, x) == pytest.approx(0.0, abs=1e-12)
    assert metrics.sem_sim(2.0 * x, x) == pytest.approx(1.0)  # scale does not matter
    e = np.eye(4)
    assert metrics.sem_sim(e, np.roll(e, 1, axis=1)) == pytest.approx(0.5)  # orthogonal


def test_r_precision_of_perfect_and_random_embeddings():
    rng = np.random.default_rng(4)
    text = rng.normal(size=(32 * 200 + 7, 64))  # the 7 left over do not fill a batch: dropped
    assert metrics.r_precision(text, text) == {1: 1.0, 2: 1.0, 3: 1.0}
    chance = metrics.r_precision(text, rng.normal(size=text.shape), seed=1)
    for k in (1, 2, 3):
        assert chance[k] == pytest.approx(k / 32, abs=0.01)
    collapsed = np.ones((64, 4))  # every motion alike: ties count against the match
    assert metrics.r_precision(collapsed, collapsed, top_k=(1, 32)) == {1: 0.0, 32: 1.0}


def test_diversity_of_a_regular_simplex():
    d = 0.7
    simplex = np.eye(10) * d / np.sqrt(2)  # 10 points, every pair d apart
    assert metrics.diversity(simplex) == pytest.approx(d)
    assert metrics.diversity(np.array([[0.0, 0.0], [3.0, 4.0]]), n_pairs=5) == pytest.approx(5.0)


def test_object_contact_error_of_a_foot_passing_through_the_target():
    j = standing_joints(speed_mps=0.9)  # the body and its feet move along +x
    foot = metrics.EFFECTOR_JOINTS["right_foot"]
    assert foot == 11 and metrics.EFFECTOR_JOINTS["left_wrist"] == 20
    target = j[12, foot].copy()  # where the toe is at frame 12
    assert metrics.object_contact_error_m(j, foot, target) == pytest.approx(0.0, abs=1e-12)  # closest approach
    assert metrics.object_contact_error_m(j, foot, target, contact_frame=15) == pytest.approx(0.09)  # 3 frames late
    moving = j[:, foot] + np.array([0.0, 0.0, 0.2])  # a target riding 20 cm above the toe
    assert metrics.object_contact_error_m(j, foot, moving) == pytest.approx(0.2)
    assert metrics.object_directed_accuracy([0.0, 0.1, 0.15, 0.3]) == pytest.approx(0.75)
    assert metrics.object_directed_accuracy([0.05, 0.1], threshold_m=0.05) == pytest.approx(0.5)


def test_head_consistency_ignores_a_constant_camera_offset_in_velocity():
    j = standing_joints(speed_mps=0.5)
    head = j[:, metrics.HEAD_JOINT]
    camera = head + np.array([0.1, 0.0, 0.05])  # mounted in front of and above the head joint
    h = metrics.head_consistency(head, camera)
    assert h["position_m"] == pytest.approx(np.hypot(0.1, 0.05))
    assert h["velocity_m_per_s"] == pytest.approx(0.0, abs=1e-9)
    lagging = np.roll(camera, 1, axis=0)  # one frame behind: its velocity matches the head's except at the start
    lagging[0] = camera[0]
    assert metrics.head_consistency(head, lagging)["velocity_m_per_s"] == pytest.approx(0.5 / (T - 1))


def test_latent_and_object_metrics_name_the_bad_argument():
    x = np.random.default_rng(5).normal(size=(40, 8))
    nan = x.copy()
    nan[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"frechet_distance: b has 1 non-finite"):
        metrics.frechet_distance(x, nan)
    with pytest.raises(ValueError, match=r"frechet_distance: a .* and b .* different embedding sizes"):
        metrics.frechet_distance(x, x[:, :4])
    with pytest.raises(ValueError, match=r"m_fid: pred_emb has 1 non-finite"):
        metrics.m_fid(nan, x)
    with pytest.raises(ValueError, match=r"sem_sim: gt_emb has 1 non-finite"):
        metrics.sem_sim(x, nan)
    with pytest.raises(ValueError, match=r"sem_sim: pred_emb \(40, 8\) and gt_emb \(39, 8\) must have the same shape"):
        metrics.sem_sim(x, x[:-1])
    with pytest.raises(ValueError, match=r"sem_sim: pred_emb has 1 rows of zero length"):
        metrics.sem_sim(np.vstack([np.zeros(8), x[1:]]), x)
    with pytest.raises(ValueError, match=r"r_precision: motion_emb has 1 non-finite"):
        metrics.r_precision(x, nan)
    with pytest.raises(ValueError, match=r"r_precision: text_emb \(40, 8\) and motion_emb \(40, 4\)"):
        metrics.r_precision(x, x[:, :4])
    with pytest.raises(ValueError, match=r"hold 20 pairs, fewer than one batch of 32"):
        metrics.r_precision(x[:20], x[:20])
    with pytest.raises(ValueError, match=r"top_k must be ranks between 1 and batch=32"):
        metrics.r_precision(x, x, top_k=(0,))
    with pytest.raises(ValueError, match=r"diversity: emb has 1 non-finite"):
        metrics.diversity(nan)
    with pytest.raises(ValueError, match=r"diversity: emb must be \(N>=2, D\).*got shape \(8,\)"):
        metrics.diversity(x[0])

    j = standing_joints()
    with pytest.raises(ValueError, match=r"object_contact_error_m: joints has 1 non-finite"):
        bad = j.copy()
        bad[2, 3, 0] = np.nan
        metrics.object_contact_error_m(bad, 11, np.zeros(3))
    with pytest.raises(ValueError, match=r"object_contact_error_m: joints must be"):
        metrics.object_contact_error_m(j[0], 11, np.zeros(3))
    with pytest.raises(ValueError, match=r"target_xyz must be \(3,\) or \(T=31, 3\).*got \(2,\)"):
        metrics.object_contact_error_m(j, 11, np.zeros(2))
    with pytest.raises(ValueError, match=r"target_xyz has non-finite"):
        metrics.object_contact_error_m(j, 11, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"joint_index must be a joint index in \[0, 24\), got 30"):
        metrics.object_contact_error_m(j, 30, np.zeros(3))
    with pytest.raises(ValueError, match=r"contact_frame 40 is outside the motion's 31 frames"):
        metrics.object_contact_error_m(j, 11, np.zeros(3), contact_frame=40)
    with pytest.raises(ValueError, match=r"object_directed_accuracy: errors_m must be finite"):
        metrics.object_directed_accuracy([0.1, np.nan])
    with pytest.raises(ValueError, match=r"object_directed_accuracy: errors_m must be \(N>=1,\)"):
        metrics.object_directed_accuracy([])
    head = j[:, metrics.HEAD_JOINT]
    with pytest.raises(ValueError, match=r"head_consistency: observed_head_xyz has 1 non-finite"):
        obs = head.copy()
        obs[0, 0] = np.inf
        metrics.head_consistency(head, obs)
    with pytest.raises(ValueError, match=r"head_consistency: pred_head_xyz \(31, 3\) and observed_head_xyz \(30, 3\)"):
        metrics.head_consistency(head, head[1:])
    with pytest.raises(ValueError, match=r"head_consistency: pred_head_xyz must be \(T>=2, 3\)"):
        metrics.head_consistency(j[:, :, :], head)


def test_motion_descriptors_of_a_body_walking_turning_and_raising_its_right_hand():
    from engine import rotations as rot
    from engine import skeleton as sk
    from engine.metrics import motion_descriptors

    pose, trans = sk.rest_pose_upright(60)  # facing +x
    trans = trans.copy()
    trans[:, 0] += np.linspace(0, 1.5, 60)  # 1.5 m forward
    still = motion_descriptors(sk.joints_from_pose(*sk.rest_pose_upright(60)))
    assert all(abs(v) < 1e-6 for k, v in still.items()), still
    walked = motion_descriptors(sk.joints_from_pose(pose, trans))
    assert walked["forward_m"] == pytest.approx(1.5, abs=0.01) and abs(walked["yaw_deg"]) < 0.5
    turned = pose.copy()
    turn = rot.matrix_to_axis_angle(rot.axis_angle_to_matrix(np.array([0, 0, np.pi / 2])) @
                                    rot.axis_angle_to_matrix(pose[:, 0]))
    turned[-1, 0] = turn[-1]
    assert motion_descriptors(sk.joints_from_pose(turned, trans))["yaw_deg"] == pytest.approx(90, abs=1)
    raised = pose.copy()
    raised[30:, 17] = [0, 0, -1.5]  # right shoulder (SMPL frame: the arm along -x): up over the head
    d = motion_descriptors(sk.joints_from_pose(raised, trans))
    assert d["rwrist_raised_s"] == pytest.approx(1.0, abs=0.05) and d["lwrist_raised_s"] == 0


def test_sway_of_a_raised_hand_waving_at_a_known_frequency():
    from engine.metrics import SWAY_WINDOW_S, motion_descriptors

    fps, amplitude_m, freq_hz = 30.0, 0.1, 2.0
    pose, trans = sk.rest_pose_upright(120)
    joints = sk.joints_from_pose(pose, trans)
    t = np.arange(120) / fps
    joints[:, 21] = joints[:, 17] + np.stack([0 * t, amplitude_m * np.sin(2 * np.pi * freq_hz * t), 0 * t + 0.2], 1)
    k = int(round(SWAY_WINDOW_S * fps)) | 1
    gain = np.sin(np.pi * freq_hz * k / fps) / (k * np.sin(np.pi * freq_hz / fps))  # the moving average's
    expected = amplitude_m * (1 - gain) / np.sqrt(2)
    d = motion_descriptors(joints, fps)
    assert d["rwrist_sway_m"] == pytest.approx(expected, rel=0.05)
    joints[:, 21] = joints[:, 17] + np.array([0.0, 0.0, 0.2])  # held still: no sway
    assert motion_descriptors(joints, fps)["rwrist_sway_m"] == pytest.approx(0.0, abs=1e-9)


def test_yaw_keeps_its_sign_past_half_a_turn():
    from engine.metrics import motion_descriptors

    pose, trans = sk.rest_pose_upright(60)
    yaw = np.linspace(0.0, -np.radians(200.0), 60)  # a right turn of 200 degrees
    R = rot.rotation_about_z(yaw) @ sk.R_WORLD_BODY_UPRIGHT
    pose[:, 0] = rot.matrix_to_axis_angle(R)
    d = motion_descriptors(sk.joints_from_pose(pose, trans))
    assert d["yaw_deg"] == pytest.approx(-200.0, abs=1.0)

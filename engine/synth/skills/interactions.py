"""Skills that act on an object the skill places itself: kick a ball, reach or touch a
point on a table, pick a box up from the floor, point at an object, sit on a chair.

Each one reports the moment of contact as an interaction (frame, joint); the head
looks at the object while the skill acts on it. Objects are static in the scene, so
a picked box is grasped and lifted a little, then set down where it lay.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from engine import skeleton as sk
from engine.data.clip import SceneObject
from engine.scene import seat_height_m, table_top_height_m
from engine.synth import ik
from engine.synth.skills.base import (
    ANKLE_Z_M, J, SIDE_SIGN, SIDES, STANCE_ANKLE_XY_M, STANDING_PELVIS_Z_M, BodyState, Plan, Skill, Stance,
    Step, body_fk, envelope, foot_track, n_frames_for, pick_side, smoothstep, times,
    yaw_quat_wxyz,
)
from engine.synth.skills.gestures import bend_trunk, set_hand

TOE_OFFSET_M = {side: ik.OFFSETS_M[J[f"{side}_foot"]] for side in SIDES}  # ankle -> toe joint, body axes


def _frame_time(t_s: float, fps: float) -> float:
    return round(t_s * fps) / fps


def _look(plan: Plan, point: np.ndarray, weight: np.ndarray) -> None:
    plan.look[:] = point
    plan.look_w = np.maximum(plan.look_w, weight)


def _pelvis_for_ankle(xy: np.ndarray, yaw: float, foot: int) -> np.ndarray:
    """Pelvis floor point whose neutral stance puts ankle `foot` on xy."""
    c, s = np.cos(yaw), np.sin(yaw)
    off = STANCE_ANKLE_XY_M[foot]
    return xy - np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])


def _best_posture(stance: Stance, angles_rad: np.ndarray, drops_m: np.ndarray, backs_m: np.ndarray,
                  pelvis_share: float, hands: dict[str, np.ndarray], cost: np.ndarray) -> int:
    """Index of the cheapest candidate posture (trunk bend, pelvis drop, pelvis moved back;
    K of each) whose hands meet their targets (side -> (3,)) within 1 cm with every
    joint within its limits; all K candidates are solved at once, as K frames."""
    from engine.limits import limit_excess_deg
    from engine.synth.compose import realize

    plan = Plan.hold(stance, len(angles_rad) - 1)
    bend_trunk(plan, angles_rad, pelvis_share=pelvis_share)
    plan.pelvis_z = plan.pelvis_z - drops_m
    plan.pelvis_xy = plan.pelvis_xy - backs_m[:, None] * stance.forward
    for side, point in hands.items():
        set_hand(plan, side, np.broadcast_to(point, (len(angles_rad), 3)), np.ones(len(angles_rad)),
                 out=1.0 if len(hands) == 2 else 0.5, down=0.6 if len(hands) == 2 else 1.0, back=0.3)
    pose_aa, trans = realize(plan, clamp=False)
    joints = sk.joints_from_pose(pose_aa, trans)
    error = np.max([np.linalg.norm(joints[:, J[f"{side}_hand"]] - p, axis=-1) for side, p in hands.items()], axis=0)
    excess = limit_excess_deg(pose_aa)
    excess[:, [J["neck"], J["head"]]] = 0.0
    ok = (error < 0.01) & (excess.max(-1) < 0.5)
    return int(np.argmin(np.where(ok, cost, np.inf))) if ok.any() else int(np.argmin(error + 0.01 * excess.max(-1)))


class KickBall(Skill):
    """Step beside the ball with the support foot, swing the kicking leg back and strike
    the ball with the toes, follow through and put the foot down beside the other. A ball
    farther than PRESTEP_BEYOND_M is walked up to: the kicking foot first steps half way."""

    name, needs, loops = "kick_ball", "ball", False
    max_s = 4.5
    DISTANCE_M = (0.5, 1.4)  # ball centre ahead of the pelvis: only the egocentric view tells where
    PRESTEP_BEYOND_M = 0.95

    def sample_params(self, rng, duration_s):
        params = {"duration_s": float(min(duration_s, self.max_s)), "side": pick_side(rng),
                  "distance_m": float(rng.uniform(*self.DISTANCE_M)), "lateral_m": float(rng.uniform(0.05, 0.15)),
                  "diameter_m": float(rng.uniform(0.18, 0.26)), "approach_s": float(rng.uniform(0.5, 0.65)),
                  "windup_s": float(rng.uniform(0.3, 0.45)), "strike_s": float(rng.uniform(0.15, 0.22)),
                  "recover_s": float(rng.uniform(0.7, 0.9)), "toe_pitch_deg": float(rng.uniform(15.0, 35.0))}
        params["prestep_s"] = float(rng.uniform(0.4, 0.5)) if params["distance_m"] > self.PRESTEP_BEYOND_M else 0.0
        phases = ("prestep_s", "approach_s", "windup_s", "strike_s", "recover_s")
        # besides the phases, plan() spends 0.15 s before moving, 0.1 s standing at the end and a frame of
        # rounding (0.3 s), and a walk-up's 0.02 s pause plus the strike's rounding to a frame
        reserve_s = 0.3 + (0.05 if params["prestep_s"] > 0 else 0.0)
        scale = min(1.0, (params["duration_s"] - reserve_s) / sum(params[p] for p in phases))
        for p in phases:  # a short budget: the same kick, quicker
            params[p] *= scale
        return params

    def place_target(self, rng, state, params):
        stance = Stance.of(state)
        xy = stance.to_world(params["distance_m"], SIDE_SIGN[params["side"]] * params["lateral_m"])
        d = params["diameter_m"]
        return SceneObject("ball", (float(xy[0]), float(xy[1]), d / 2), yaw_quat_wxyz(stance.yaw), (d, d, d))

    def plan(self, state, params, target, fps):
        stance = Stance.of(state)
        n = n_frames_for(params["duration_s"], fps)
        plan, t = Plan.hold(stance, n), times(n, fps)
        kick = SIDES.index(params["side"])
        support = 1 - kick
        ball = np.asarray(target.pos, np.float64)
        fwd, left = stance.forward, stance.left
        yaw = stance.yaw
        # 0. a far ball: the kicking foot steps half way to where the support foot will go
        support_xy = ball[:2] - 0.2 * fwd - SIDE_SIGN[SIDES[kick]] * 0.2 * left
        t_move = 0.15  # the body starts moving
        start = stance.foot_poses()[kick]
        steps = []
        prestep_s = params.get("prestep_s", 0.0)  # absent in params drawn before it existed
        if prestep_s > 0:
            ahead_m = float((support_xy - stance.foot_poses()[support][:2]) @ fwd)
            start = np.array([*(start[:2] + 0.5 * ahead_m * fwd), yaw])
            steps.append(Step(kick, t_move, t_move + prestep_s, tuple(start), 0.07))
        # 1. the support foot steps beside and a little behind the ball
        t_pre = t_move + prestep_s  # the kicking foot is planted (again) from here
        t0 = t_pre + (0.02 if prestep_s > 0 else 0.0)
        t1 = t0 + params["approach_s"]
        end = Stance(_pelvis_for_ankle(support_xy, yaw, support), yaw)
        steps.append(Step(support, t0, t1, (*support_xy, yaw), 0.06))
        feet = foot_track(n, fps, stance.foot_poses(), steps)
        plan.set_feet(feet)
        walked_contacts = plan.contacts.copy()
        # 2. the kicking foot: lift, wind up, strike (toe on the ball centre), follow through, land
        R_contact = ik.foot_rotation(yaw, np.deg2rad(params["toe_pitch_deg"]))
        contact = ball - R_contact @ TOE_OFFSET_M[SIDES[kick]]
        land = end.foot_poses()[kick]
        t_lift = t1 + 0.03
        t_wind = t1 + params["windup_s"]
        t_hit = _frame_time(t_wind + params["strike_s"], fps)
        rec = params["recover_s"]
        t_follow, t_above, t_land = t_hit + 0.25 * rec, t_hit + 0.7 * rec, t_hit + rec
        if t_land + 0.1 > t[-1]:
            raise ValueError(f"kick_ball needs {t_land + 0.1:.2f} s, got {t[-1]:.2f} s")
        z0 = ANKLE_Z_M[kick]
        wind = contact[:2] - 0.35 * fwd
        # the heel rises first, the foot pivoting on its planted toes
        t_heel = max(t0 + 0.1, t1 - 0.3)
        heel_rad = np.deg2rad(25.0)
        toe0 = np.array([*start[:2], z0]) + ik.foot_rotation(yaw, 0.0) @ TOE_OFFSET_M[SIDES[kick]]
        heel = (t > t_heel) & (t <= t_lift)
        heel_pitch = heel_rad * smoothstep((t[heel] - t_heel) / (t_lift - t_heel))
        R_heel = ik.foot_rotation(np.full(heel.sum(), yaw), heel_pitch)
        plan.ankle[heel, kick] = toe0 - R_heel @ TOE_OFFSET_M[SIDES[kick]]
        plan.foot_pitch[heel, kick] = heel_pitch
        lifted = toe0 - ik.foot_rotation(yaw, heel_rad) @ TOE_OFFSET_M[SIDES[kick]]
        keys_t = [t_lift, t_lift + 0.12, t_wind, t_hit, t_follow, t_above, t_land]
        keys = np.array([
            lifted, lifted + [0, 0, 0.06], [*wind, z0 + 0.2], contact,
            [*(contact[:2] + 0.2 * fwd), contact[2] + 0.12], [*land[:2], z0 + 0.06], [*land[:2], z0],
        ])
        pitch_keys = np.array([heel_rad, heel_rad, np.deg2rad(35.0), np.deg2rad(params["toe_pitch_deg"]),
                               np.deg2rad(15.0), 0.0, 0.0])
        during = (t > t_lift) & (t < t_land)
        spline = CubicSpline(keys_t, keys, bc_type="clamped")
        pitch = CubicSpline(keys_t, pitch_keys, bc_type="clamped")
        plan.ankle[during, kick] = spline(t[during])
        plan.foot_pitch[during, kick] = pitch(t[during])
        plan.ankle[t >= t_land, kick] = [*land[:2], z0]
        plan.ankle[during, kick, 2] = np.maximum(plan.ankle[during, kick, 2], z0 + 0.01)
        plan.ankle[(t >= t_pre) & (t <= t_heel), kick] = [*start[:2], z0]
        plan.ankle_pitch[:, kick] = np.deg2rad(10.0)
        plan.ankle_pitch_w[:, kick] = (envelope(t, t_lift + 0.05, t_hit - 0.03, 0.12)
                                       + envelope(t, t_hit + 0.06, t_above, 0.15))
        plan.contacts[:, kick] = np.where(t < t_pre, walked_contacts[:, kick], (t <= t_heel) | (t >= t_land))
        plan.contacts[:, kick + 2] = np.where(t < t_pre, walked_contacts[:, kick + 2], (t <= t_lift) | (t >= t_land))
        # the pelvis moves over the support foot, then settles in the end stance
        shift = smoothstep(np.clip((t - t_move) / (t_hit - t_move), 0, 1) ** 1.3)  # lags: the rear hip stays in range
        over_support = end.xy + 0.04 * SIDE_SIGN[SIDES[support]] * left
        settle = smoothstep((t - t_land) / 0.4)
        target_xy = (1 - settle)[:, None] * over_support + settle[:, None] * end.xy
        plan.pelvis_xy = (1 - shift)[:, None] * stance.xy + shift[:, None] * target_xy
        plan.pelvis_z = plan.pelvis_z - 0.04 * envelope(t, t_move, t_land + 0.3, 0.3)
        plan.tilt[:, 0] = np.deg2rad(14.0) * envelope(t, t_move, t_land + 0.3, 0.4)
        for side in SIDES:  # the arms counter the leg
            sign = 1.0 if side == SIDES[kick] else -1.0
            swing = sign * np.deg2rad(25.0) * np.sin(np.pi * np.clip((t - t_lift) / (t_land - t_lift), 0, 1))
            plan.rotate_upper(f"{side}_shoulder", ik.rot_x(swing))
        _look(plan, ball, envelope(t, 0.0, t_land + 0.2, 0.4))
        plan.end = end
        plan.interactions.append((int(round(t_hit * fps)), f"{SIDES[kick]}_foot"))
        return plan


class ReachTable(Skill):
    """Lean over a table and touch a point on its top with one hand."""

    name, needs, loops = "reach_table", "table", False
    max_s = 5.0

    def sample_params(self, rng, duration_s):
        return {"duration_s": float(min(duration_s, self.max_s)), "side": pick_side(rng),
                "edge_m": float(rng.uniform(0.25, 0.35)), "inset_m": float(rng.uniform(0.08, 0.18)),
                "lateral_m": float(rng.uniform(0.1, 0.25)),
                "size_m": tuple(float(v) for v in rng.uniform([0.8, 0.6, 0.72], [1.2, 0.8, 0.8])),
                "table_shift_m": float(rng.uniform(-0.2, 0.2)), "reach_s": float(rng.uniform(0.8, 1.2)),
                "hold_s": float(rng.uniform(0.4, 1.2))}

    def place_target(self, rng, state, params):
        stance = Stance.of(state)
        sx, sy, sz = params["size_m"]  # the table's long side runs across the person
        lateral = SIDE_SIGN[params["side"]] * params["lateral_m"]
        shift = np.clip(params["table_shift_m"], -(sx / 2 - 0.15) - lateral, (sx / 2 - 0.15) - lateral)
        xy = stance.to_world(params["edge_m"] + sy / 2, lateral + shift)
        return SceneObject("table", (float(xy[0]), float(xy[1]), sz / 2), yaw_quat_wxyz(stance.yaw + np.pi / 2),
                           (sx, sy, sz))

    @staticmethod
    def reach_point(state: BodyState, params: dict, table: SceneObject) -> np.ndarray:
        """(3,) the point on the table top the hand joint touches (2 cm above the surface)."""
        stance = Stance.of(state)
        xy = stance.to_world(params["edge_m"] + params["inset_m"], SIDE_SIGN[params["side"]] * params["lateral_m"])
        return np.array([*xy, table_top_height_m(table) + 0.02])

    def plan(self, state, params, target, fps):
        stance = Stance.of(state)
        n = n_frames_for(params["duration_s"], fps)
        plan, t = Plan.hold(stance, n), times(n, fps)
        side = params["side"]
        point = self.reach_point(state, params, target)
        angles = np.deg2rad(np.arange(0.0, 71.0, 2.5))
        backs = 0.1 * np.sin(angles)
        i = _best_posture(stance, angles, np.zeros_like(angles), backs, 0.5, {side: point}, angles)
        ramp = min(params["reach_s"], (t[-1] - 0.4) / 2.5)
        t_touch = _frame_time(0.1 + ramp, fps)
        t_end = min(t[-1] - 0.05, t_touch + params["hold_s"] + ramp)
        w = envelope(t, 0.1, t_end, ramp)
        bend_trunk(plan, angles[i] * w, pelvis_share=0.5)
        plan.pelvis_xy = plan.pelvis_xy - (backs[i] * w)[:, None] * stance.forward
        approach = 1.0 - smoothstep((t - 0.1) / ramp)  # the hand comes down onto the point from above
        set_hand(plan, side, point + np.outer(approach, [0, 0, 0.12]), w, out=0.5, down=1.0, back=0.5)
        _look(plan, point, w)
        plan.interactions.append((int(round(t_touch * fps)), f"{side}_hand"))
        return plan


class PickBox(Skill):
    """Squat and lean to a box on the floor, grip its sides with both hands, lift it a
    little, set it down and stand up again."""

    name, needs, loops = "pick_box", "box", False
    max_s = 6.0

    def sample_params(self, rng, duration_s):
        return {"duration_s": float(min(duration_s, self.max_s)), "distance_m": float(rng.uniform(0.45, 0.6)),
                "size_m": tuple(float(v) for v in rng.uniform([0.3, 0.3, 0.3], [0.45, 0.45, 0.45])),
                "down_s": float(rng.uniform(0.9, 1.3)), "lift_m": float(rng.uniform(0.03, 0.1)),
                "hold_s": float(rng.uniform(0.5, 1.2))}

    def place_target(self, rng, state, params):
        stance = Stance.of(state)
        xy = stance.to_world(params["distance_m"])
        sx, sy, sz = params["size_m"]
        return SceneObject("box", (float(xy[0]), float(xy[1]), sz / 2), yaw_quat_wxyz(stance.yaw), (sx, sy, sz))

    @staticmethod
    def grasp_points(state: BodyState, box: SceneObject) -> np.ndarray:
        """(2, 3) left and right hand-joint targets on the box's side faces, in their upper half."""
        stance = Stance.of(state)
        centre = np.asarray(box.pos, np.float64) + [0.0, 0.0, 0.25 * box.size[2]]
        half = box.size[1] / 2 + 0.015
        return np.stack([centre + np.array([*(s * half * stance.left), 0.0]) for s in (1.0, -1.0)])

    def plan(self, state, params, target, fps):
        stance = Stance.of(state)
        n = n_frames_for(params["duration_s"], fps)
        plan, t = Plan.hold(stance, n), times(n, fps)
        grips = self.grasp_points(state, target)
        # postures: pelvis drop D, trunk bend a, pelvis back 0.55 D; take the cheapest that reaches
        D, A, B = np.meshgrid(np.linspace(0.1, 0.45, 15), np.deg2rad(np.linspace(20.0, 90.0, 15)), (0.35, 0.55),
                              indexing="ij")
        D, A, B = D.ravel(), A.ravel(), B.ravel() * D.ravel()
        i = _best_posture(stance, A, D, B, 0.6, {"left": grips[0], "right": grips[1]}, D + 0.3 * A)
        ramp = min(params["down_s"], (t[-1] - 0.6) / 2.5)
        t_grasp = _frame_time(0.1 + ramp, fps)
        t_up = min(t[-1] - 0.05, t_grasp + params["hold_s"] + 0.6 + ramp)
        w = envelope(t, 0.1, t_up, ramp)
        bend_trunk(plan, A[i] * w, pelvis_share=0.6)
        plan.pelvis_z = plan.pelvis_z - D[i] * w
        plan.pelvis_xy = plan.pelvis_xy - (B[i] * w)[:, None] * stance.forward
        lift = params["lift_m"] * envelope(t, t_grasp + 0.15, t_grasp + 0.15 + params["hold_s"], 0.3)
        approach = 1.0 - smoothstep((t - 0.1) / ramp)
        for k, side in enumerate(SIDES):
            out = SIDE_SIGN[side] * 0.1 * approach  # the hands close in on the faces
            path = grips[k] + np.outer(lift, [0, 0, 1.0]) + out[:, None] * np.array([*stance.left, 0.0])
            set_hand(plan, side, path, w, out=1.0, down=0.6, back=0.3)
        _look(plan, np.asarray(target.pos, np.float64), w)
        plan.interactions += [(int(round(t_grasp * fps)), "left_hand"), (int(round(t_grasp * fps)), "right_hand")]
        return plan


class PointAt(Skill):
    """Point at an object a few metres away with a straight arm, looking at it."""

    name, needs, loops = "point_at", "box", False  # the object is a box or a ball; the skill places it
    max_s = 5.0

    def sample_params(self, rng, duration_s):
        side = pick_side(rng)
        bearing = rng.uniform(-20.0, 70.0) * SIDE_SIGN[side]
        return {"duration_s": float(min(duration_s, self.max_s)), "side": side,
                "distance_m": float(rng.uniform(1.5, 3.0)), "bearing_deg": float(bearing),
                "kind": "ball" if rng.random() < 0.5 else "box", "object_size_m": float(rng.uniform(0.2, 0.4)),
                "raise_s": float(rng.uniform(0.6, 0.9)), "hold_s": float(rng.uniform(0.8, 2.0))}

    def place_target(self, rng, state, params):
        stance = Stance.of(state)
        b = np.deg2rad(params["bearing_deg"])
        xy = stance.to_world(params["distance_m"] * np.cos(b), params["distance_m"] * np.sin(b))
        s = params["object_size_m"]
        return SceneObject(params["kind"], (float(xy[0]), float(xy[1]), s / 2), yaw_quat_wxyz(stance.yaw + b),
                           (s, s, s))

    def plan(self, state, params, target, fps):
        stance = Stance.of(state)
        n = n_frames_for(params["duration_s"], fps)
        plan, t = Plan.hold(stance, n), times(n, fps)
        side = params["side"]
        obj = np.asarray(target.pos, np.float64)
        ramp = min(params["raise_s"], (t[-1] - 0.3) / 2.5)
        t_point = _frame_time(0.1 + ramp, fps)
        w = envelope(t, 0.1, min(t[-1] - 0.05, t_point + params["hold_s"] + ramp), ramp)
        twist = np.clip(np.deg2rad(params["bearing_deg"]) * 0.3, -0.35, 0.35)
        for joint in ("spine2", "spine3"):
            plan.rotate_upper(joint, ik.rot_y(0.5 * twist * w))
        P, _ = body_fk(plan)
        shoulder = P[:, J[f"{side}_shoulder"]]
        direction = obj - shoulder
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        set_hand(plan, side, shoulder + 0.99 * ik.arm_reach_m(side) * direction, w, out=0.3, down=1.0, back=0.0)
        _look(plan, obj, w)
        plan.interactions.append((int(round(t_point * fps)), f"{side}_hand"))
        return plan


class SitChair(Skill):
    """Sit down on the chair behind, stay seated a while, stand up again."""

    name, needs, loops = "sit_chair", "chair", False
    max_s = 7.0

    def sample_params(self, rng, duration_s):
        return {"duration_s": float(min(duration_s, self.max_s)),
                "size_m": tuple(float(v) for v in rng.uniform([0.42, 0.42, 0.8], [0.5, 0.5, 0.95])),
                "gap_m": float(rng.uniform(0.15, 0.22)), "sit_s": float(rng.uniform(1.0, 1.4)),
                "seated_s": float(rng.uniform(0.8, 2.5)), "lean_deg": float(rng.uniform(25.0, 40.0))}

    def place_target(self, rng, state, params):
        stance = Stance.of(state)
        sx, sy, sz = params["size_m"]
        xy = stance.to_world(-(params["gap_m"] + sx / 2))
        return SceneObject("chair", (float(xy[0]), float(xy[1]), sz / 2), yaw_quat_wxyz(stance.yaw), (sx, sy, sz))

    def plan(self, state, params, target, fps):
        stance = Stance.of(state)
        n = n_frames_for(params["duration_s"], fps)
        plan, t = Plan.hold(stance, n), times(n, fps)
        seat_xy = np.asarray(target.pos[:2], np.float64) + 0.06 * stance.forward
        seat_z = seat_height_m(target) + 0.1
        ramp = min(params["sit_s"], (t[-1] - 0.3) / 2.2)
        t_seated = _frame_time(0.1 + ramp, fps)
        t_end = min(t[-1] - 0.05, t_seated + params["seated_s"] + ramp)
        down = envelope(t, 0.1, t_end, ramp)  # 1 = seated
        back = envelope(t, 0.05, t_end - 0.05, ramp)  # the hips go back a little before they go down
        plan.pelvis_xy = stance.xy + back[:, None] * (seat_xy - stance.xy)
        plan.pelvis_z = STANDING_PELVIS_Z_M + down * (seat_z - STANDING_PELVIS_Z_M)
        lean = np.deg2rad(params["lean_deg"]) * np.sin(np.pi * down) ** 2 + np.deg2rad(8.0) * down
        bend_trunk(plan, lean, pelvis_share=0.6)
        for side in SIDES:  # the hands come to rest on the thighs
            plan.rotate_upper(f"{side}_shoulder", ik.rot_x(-np.deg2rad(35.0) * down))
            plan.rotate_upper(f"{side}_elbow", ik.rot_y(-SIDE_SIGN[side] * np.deg2rad(40.0) * down))
        # seated, the person glances down at the seat between the knees; that is the interaction
        t_look = _frame_time(min(t_seated + 0.6, t_end - ramp), fps)
        _look(plan, np.asarray(target.pos, np.float64) + 0.1 * np.array([*stance.forward, 0.0]),
              envelope(t, t_seated - 0.3, t_end - 0.2, 0.5))
        plan.interactions.append((int(round(t_look * fps)), "pelvis"))
        return plan


SKILLS_INTERACTIONS: dict[str, Skill] = {
    "kick_ball": KickBall(),
    "reach_table": ReachTable(),
    "pick_box": PickBox(),
    "point_at": PointAt(),
    "sit_chair": SitChair(),
}

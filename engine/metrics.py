"""The project's motion metrics, in one module (DESIGN.md: "Metrics live in one module").

Every function takes world joint positions (meters, z up, floor at z = 0, SMPL
joint order of `engine.skeleton`) as numpy arrays (T, J, 3), J = 22 or 24, and,
where it is natural, batches (..., T, J, 3). All math is numpy, float64.

Sources of the definitions (REFERENCES.md, "UniEgoMotion: Metrics"):
- MPJPE, PA-MPJPE: UniEgoMotion's evaluation (global, no root alignment; per-frame
  similarity Procrustes).
- Foot sliding: EgoEgo's `compute_foot_sliding_for_smpl`, which UniEgoMotion reuses.
- Air ratio and penetration: UniEgoMotion (defined on mesh vertices; joints stand in
  for them here, see `body_point_heights_m`).
- Planted-foot displacement and the 1 cm penetration: issue 3's acceptance figures
  for the synthetic world.

Joints stand in for mesh vertices. The lowest mesh point under a foot joint is its
sole: sole height = joint z - `skeleton.STANDING_HEIGHT_M[joint]` (the joint's height
when the neutral body stands on the floor: ankle ~9.2 cm, toe 3.6 cm). A foot planted
on the floor has sole height ~0. Other joints are used as they are (a conservative
stand-in: the mesh surface lies a few centimetres below them).

Metrics in an evaluator's latent space (M-FID, SemSim, R-precision, diversity) take
(N, D) embeddings from the text-motion evaluator of issue 5 (TMR-style encoders over
the HumanML3D-style features of `engine.hml_features`); the section on them names
their sources (HumanML3D's evaluation, TMR, UniEgoMotion).
"""

from __future__ import annotations

import warnings

from dataclasses import dataclass

import numpy as np

from engine import skeleton as sk
from engine.motion import CONTACT_JOINTS, foot_contacts

FPS = 30.0  # the project's motion rate; per-frame metrics are expressed per 1/30 s frame
FOOT_JOINTS: tuple[int, ...] = tuple(sk.JOINT_INDEX[n] for n in CONTACT_JOINTS)  # L/R ankle 7, 8; L/R toe 10, 11
FOOT_STANDING_HEIGHT_M = np.array([sk.STANDING_HEIGHT_M[n] for n in CONTACT_JOINTS])  # (4,)

EGOEGO_CONTACT_HEIGHT_M = np.array([0.08, 0.08, 0.04, 0.04])  # H per foot joint: ankles 8 cm, toes 4 cm
AIR_HEIGHT_M = 0.04  # UniEgoMotion: a frame is in the air when every body point is higher than this
PENETRATION_DEPTH_M = 0.01  # issue 3: no foot sole more than 1 cm below the floor
UNIEGOMOTION_PENETRATION_DEPTH_M = 0.04  # UniEgoMotion: points below -4 cm


def _joints(x, name: str, min_joints: int = sk.NUM_BODY_JOINTS, min_frames: int = 1) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim < 3 or x.shape[-1] != 3 or x.shape[-2] < min_joints or x.shape[-3] < min_frames:
        raise ValueError(
            f"{name}: joints must be (..., T>={min_frames}, J>={min_joints}, 3) world positions in meters, "
            f"got shape {x.shape}"
        )
    return x


def _scalar_or_array(x: np.ndarray):
    return float(x) if np.ndim(x) == 0 else x


# ----------------------------------------------------------------------------- heights


def foot_sole_heights_m(joints, sole_offset: bool = True) -> np.ndarray:
    """(..., T, J, 3) -> (..., T, 4) heights (m) of the foot joints in `motion.CONTACT_JOINTS`
    order (L ankle, R ankle, L toe, R toe): their soles (joint z minus its standing height)
    when `sole_offset`, else the joints' own z."""
    joints = _joints(joints, "foot_sole_heights_m", min_joints=12)
    z = joints[..., FOOT_JOINTS, 2]
    return z - FOOT_STANDING_HEIGHT_M if sole_offset else z


def body_point_heights_m(joints, sole_offset: bool = True) -> np.ndarray:
    """(..., T, J, 3) -> (..., T, 22) heights (m) of the points that stand in for the body's
    mesh: the 22 body joints, the four foot joints replaced by their soles (`sole_offset`)."""
    joints = _joints(joints, "body_point_heights_m")
    z = joints[..., : sk.NUM_BODY_JOINTS, 2].copy()
    z[..., FOOT_JOINTS] = foot_sole_heights_m(joints, sole_offset)
    return z


# ----------------------------------------------------------------------------- accuracy


def mpjpe_m(pred, gt, per_frame: bool = False):
    """Mean per-joint position error, meters: global, world frame, no alignment of any kind.

    pred, gt: (..., T, J, 3) with J >= 22; the 22 body joints are compared (the SMPL
    hand joints are not modelled). Returns the mean over every frame and joint (float),
    or with `per_frame` the (..., T) per-frame means. Lower is better; 0 is exact.
    Source: UniEgoMotion (REFERENCES.md).
    """
    pred, gt = _pair(pred, gt, "mpjpe_m")
    err = np.linalg.norm(pred - gt, axis=-1).mean(axis=-1)  # (..., T)
    return err if per_frame else float(err.mean())


def pa_mpjpe_m(pred, gt, per_frame: bool = False):
    """Procrustes-aligned MPJPE, meters: each predicted frame is first mapped onto the
    ground truth by the similarity transform (scale, rotation, translation) that
    minimises the squared error (Umeyama / Kabsch with scale, no reflections), then
    the per-joint error is averaged as in `mpjpe_m` (22 body joints).

    It measures the pose alone: a prediction equal to the truth up to any similarity
    transform scores 0. Source: UniEgoMotion (REFERENCES.md), the usual
    `compute_similarity_transform` of the HMR/SPIN line of work.
    """
    pred, gt = _pair(pred, gt, "pa_mpjpe_m")
    lead = pred.shape[:-2]
    aligned = procrustes_align(pred.reshape(-1, *pred.shape[-2:]), gt.reshape(-1, *gt.shape[-2:]))
    err = np.linalg.norm(aligned - gt.reshape(aligned.shape), axis=-1).mean(axis=-1).reshape(lead)  # (..., T)
    return err if per_frame else float(err.mean())


def procrustes_align(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(N, J, 3) point sets -> `source` mapped by the best similarity transform onto `target`,
    frame by frame: argmin over s > 0, R in SO(3), t of sum_j |s R x_j + t - y_j|^2."""
    mu_x = source.mean(axis=-2, keepdims=True)
    mu_y = target.mean(axis=-2, keepdims=True)
    x, y = source - mu_x, target - mu_y  # (N, J, 3)
    var_x = (x * x).sum(axis=(-2, -1))  # (N,)
    K = np.einsum("nji,njk->nik", x, y)  # (N, 3, 3) sum_j x_j y_j^T
    U, s, Vt = np.linalg.svd(K)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))  # -1 would be a reflection
    z = np.stack([np.ones_like(d), np.ones_like(d), np.where(d == 0, 1.0, d)], axis=-1)  # (N, 3)
    R = np.swapaxes(Vt, -1, -2) @ (z[..., :, None] * np.swapaxes(U, -1, -2))  # (N, 3, 3) V Z U^T
    scale = (s * z).sum(axis=-1) / np.maximum(var_x, 1e-12)  # (N,)
    return scale[:, None, None] * np.einsum("nik,njk->nji", R, x) + mu_y


def _pair(pred, gt, name: str) -> tuple[np.ndarray, np.ndarray]:
    pred, gt = _joints(pred, name), _joints(gt, name)
    if pred.shape[:-2] != gt.shape[:-2]:
        raise ValueError(f"{name}: pred {pred.shape} and gt {gt.shape} have different batch or frame counts")
    return pred[..., : sk.NUM_BODY_JOINTS, :], gt[..., : sk.NUM_BODY_JOINTS, :]


# ----------------------------------------------------------------------------- feet and floor


def foot_sliding_egoego(joints, fps: float = FPS, sole_offset: bool = True):
    """EgoEgo's foot-sliding metric (EgoEgo `compute_foot_sliding_for_smpl`, as UniEgoMotion
    reports it), on the ankles (7, 8) and toes (10, 11).

    For each of the four joints, a step t -> t+1 counts when the joint's height z_t at its
    start is below the joint's contact height H (ankle 0.08 m, toe 0.04 m); the step's
    horizontal (xy) displacement, meters, is weighted by (2 - 2^(z_t / H)) (1 on the floor,
    0 at H, up to 2 below the floor). The weighted displacements are summed, divided by
    the number of frames T (not T - 1, as in EgoEgo), times 1000, then averaged over the
    four joints.

    Unit: (weighted) millimetres per frame at 30 fps: a foot sliding on the floor at
    v m/s scores ~ v / 30 * 1000 (0.15 m/s -> ~5). At another frame rate the value is
    scaled by fps / 30 so it stays "per 1/30 s frame" (at 30 fps: EgoEgo's number).
    Lower is better.

    `sole_offset` (default True, the project's choice): heights are the soles' (joint z
    minus the joint's standing height, see the module doc), which is where mesh vertices
    would be. Our floor is at z = 0 under the soles, so the raw joint heights
    (`sole_offset=False`) put a planted ankle at ~9.2 cm, above its 8 cm threshold (never
    counted) and a planted toe at 3.6 cm (weight 0.13): sliding would be under-reported
    about tenfold. EgoEgo itself measures heights above a floor it estimates at the
    planted toe joints, so its toes match ours while its planted ankles sit at ~5.6 cm
    (weight 0.38, ours 1): our ankle terms weigh more, and the numbers share the unit,
    not every digit, with the papers'.

    joints: (..., T, J>=12, 3). Returns a float, or an array (...,) for batched input.
    """
    joints = _joints(joints, "foot_sliding_egoego", min_joints=12)
    n_frames = joints.shape[-3]
    if n_frames < 2:
        return _scalar_or_array(np.zeros(joints.shape[:-3]))
    xy = joints[..., FOOT_JOINTS, :2]  # (..., T, 4, 2)
    disp = np.linalg.norm(np.diff(xy, axis=-3), axis=-1)  # (..., T-1, 4) m
    z = foot_sole_heights_m(joints, sole_offset)[..., :-1, :]  # (..., T-1, 4) height at each step's start
    H = EGOEGO_CONTACT_HEIGHT_M
    weight = np.where(z < H, np.abs(2.0 - 2.0 ** (z / H)), 0.0)
    per_joint = (disp * weight).sum(axis=-2) / n_frames * 1000.0 * (fps / FPS)  # (..., 4)
    return _scalar_or_array(per_joint.mean(axis=-1))


def planted_foot_steps_mm(joints, contacts=None, fps: float = FPS) -> np.ndarray:
    """Horizontal displacements of planted foot joints, millimetres per 1/30 s frame.

    joints: (T, J>=12, 3). contacts: (T, 4) 0/1 per foot joint in `motion.CONTACT_JOINTS`
    order (L ankle, R ankle, L toe, R toe), or None to detect them with
    `motion.foot_contacts` (near its standing height and slower than 0.4 m/s). A step
    t -> t+1 of a joint is planted when the joint is in contact at both t and t+1.
    Returns the (N,) xy displacements of those steps, scaled by fps / 30.
    """
    joints = _joints(joints, "planted_foot_steps_mm", min_joints=12)
    if joints.ndim != 3:
        raise ValueError(f"planted_foot_steps_mm: joints must be one motion (T, J, 3), got {joints.shape}")
    contacts = foot_contacts(joints, fps) if contacts is None else np.asarray(contacts)
    if contacts.shape != (joints.shape[0], len(FOOT_JOINTS)):
        raise ValueError(f"planted_foot_steps_mm: contacts must be (T={joints.shape[0]}, 4), got {contacts.shape}")
    planted = (contacts[:-1] > 0.5) & (contacts[1:] > 0.5)  # (T-1, 4)
    disp = np.linalg.norm(np.diff(joints[:, FOOT_JOINTS, :2], axis=0), axis=-1)  # (T-1, 4) m
    return disp[planted] * 1000.0 * (fps / FPS)


def planted_foot_displacement_mm(joints, contacts=None, fps: float = FPS) -> float:
    """Mean horizontal displacement of planted foot joints, millimetres per frame at 30 fps
    (see `planted_foot_steps_mm` for which steps count). A planted foot that does not
    slide scores 0; one sliding at v m/s scores v / 30 * 1000. NaN when no foot is
    planted anywhere (e.g. a motion entirely in the air).

    Threshold (issue 3, the synthetic world): < 2 mm per frame, dataset mean.
    """
    steps = planted_foot_steps_mm(joints, contacts, fps)
    return float(steps.mean()) if steps.size else float("nan")


@dataclass(frozen=True)
class GroundPenetration:
    """How far a motion goes below the floor (z = 0)."""

    n_frames: int
    frames_below: int  # frames with a foot sole more than `depth_m` below the floor
    max_depth_m: float  # depth of the lowest foot sole below the floor, m (0 if never below)
    frames_below_uniegomotion: int  # frames with any body point below -4 cm (UniEgoMotion)
    depth_m: float = PENETRATION_DEPTH_M

    @property
    def frame_fraction(self) -> float:
        """Fraction of frames with a foot sole more than `depth_m` (1 cm) below the floor."""
        return self.frames_below / self.n_frames if self.n_frames else 0.0

    @property
    def uniegomotion_fraction(self) -> float:
        """Fraction of frames with a body point more than 4 cm below the floor."""
        return self.frames_below_uniegomotion / self.n_frames if self.n_frames else 0.0


def ground_penetration(joints, depth_m: float = PENETRATION_DEPTH_M, sole_offset: bool = True) -> GroundPenetration:
    """Ground penetration of (..., T, J, 3) joints (batches: every frame of every motion).

    - `frame_fraction`: frames in which some foot sole is more than `depth_m` below the
      floor (default 1 cm; issue 3's threshold: no such frame at all), and `max_depth_m`,
      the deepest foot sole below the floor (m, >= 0).
    - `uniegomotion_fraction`: UniEgoMotion's variant, frames with any body point below
      -4 cm; body points are the joints with the feet's soles (`body_point_heights_m`).
      (UniEgoMotion counts mesh points; we count frames, the reading REFERENCES.md allows.)
    """
    soles = foot_sole_heights_m(joints, sole_offset)  # (..., T, 4)
    points = body_point_heights_m(joints, sole_offset)  # (..., T, 22)
    lowest_sole = soles.min(axis=-1).reshape(-1)  # every frame
    lowest_point = points.min(axis=-1).reshape(-1)
    return GroundPenetration(
        n_frames=int(lowest_sole.size),
        frames_below=int((lowest_sole < -depth_m).sum()),
        max_depth_m=float(max(0.0, -lowest_sole.min())) if lowest_sole.size else 0.0,
        frames_below_uniegomotion=int((lowest_point < -UNIEGOMOTION_PENETRATION_DEPTH_M).sum()),
        depth_m=depth_m,
    )


def airborne_frames(joints, sole_offset: bool = True) -> np.ndarray:
    """(..., T, J, 3) -> (..., T) bool: every body point is more than 4 cm above the floor.

    UniEgoMotion tests every mesh vertex; here the body points of `body_point_heights_m`
    stand in for them (the four foot soles, the lowest points of a standing body, and the
    other 18 body joints, so a body sitting or lying on the floor is not in the air).
    """
    return body_point_heights_m(joints, sole_offset).min(axis=-1) > AIR_HEIGHT_M


def air_ratio(joints, sole_offset: bool = True):
    """Fraction of frames in the air (UniEgoMotion's air ratio; see `airborne_frames`).

    0 for a body with a foot on the floor throughout, 1 for a body floating 10 cm up.
    Threshold (issue 3, the synthetic world): < 0.02 outside jumps. Lower is better for
    motions without jumps. Returns a float, or an array (...,) for batched input.
    """
    return _scalar_or_array(airborne_frames(joints, sole_offset).mean(axis=-1))


# ----------------------------------------------------------------------------- joint limits


def joint_limit_violation_ratio(pose_aa) -> float:
    """Fraction of (frame, body joint) pairs whose rotation is outside the human joint
    limits of `engine.limits` (its `joint_limit_violations`: (T, 24, 3) axis-angle ->
    (T, 22) bool). 0 for the rest pose; lower is better. The limits and their sources
    are documented in `engine.limits`."""
    from engine.limits import joint_limit_violations  # imported here: the limits module is optional to the rest

    pose_aa = np.asarray(pose_aa, np.float64)
    if pose_aa.ndim != 3 or pose_aa.shape[1:] != (sk.NUM_JOINTS, 3):
        raise ValueError(f"joint_limit_violation_ratio: pose_aa must be (T, 24, 3) axis-angle, got {pose_aa.shape}")
    return float(np.asarray(joint_limit_violations(pose_aa), bool).mean())


# ----------------------------------------------------------------------------- evaluator latent space
#
# Metrics on embeddings: (N, D) arrays, one row per motion (or text), from the text-motion
# evaluator (TMR-style encoders over `engine.hml_features` features, 256-d latents).
# Sources: HumanML3D's evaluation (Guo et al. 2022: FID, R-precision over batches of 32,
# diversity over 300 pairs), TMR (Petrovich et al. 2023: cosine similarity), UniEgoMotion
# (M-FID of L2-normalised embeddings, SemSim).

R_PRECISION_BATCH = 32  # HumanML3D: R-precision ranks each text against 32 motions
DIVERSITY_PAIRS = 300  # HumanML3D: diversity over 300 random pairs


def _embeddings(x, name: str, fn: str, min_rows: int = 1) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[0] < min_rows or x.shape[1] < 1:
        raise ValueError(f"{fn}: {name} must be (N>={min_rows}, D) embeddings, one row per sample, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{fn}: {name} has {int((~np.isfinite(x)).sum())} non-finite values (NaN or inf)")
    return x


def _unit_rows(x: np.ndarray, name: str, fn: str) -> np.ndarray:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    if (norm < 1e-12).any():
        raise ValueError(f"{fn}: {name} has {int((norm < 1e-12).sum())} rows of zero length (no direction to compare)")
    return x / norm


def _same_shape(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str, fn: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{fn}: {name_a} {a.shape} and {name_b} {b.shape} must have the same shape (matching rows)")


def frechet_distance(a, b) -> float:
    """Frechet distance between Gaussians fitted to two embedding sets (the FID formula).

    a: (N, D), b: (M, D) with N, M >= 2. With means mu and covariances S (unbiased,
    `np.cov`): ||mu_a - mu_b||^2 + tr(S_a + S_b - 2 (S_a S_b)^(1/2)), in squared
    embedding units. 0 for identical sets; clamped at 0 against rounding.
    The matrix square root is scipy.linalg.sqrtm's (the usual FID code's: pytorch-fid,
    HumanML3D) when scipy is installed, else a symmetric eigendecomposition; both
    agree on full-rank covariances. Use N, M well above D: with fewer samples than
    dimensions the covariances are singular and sqrtm loses digits (~1e-7).
    Source: HumanML3D's evaluation (FID), after Heusel et al. 2017.
    """
    a = _embeddings(a, "a", "frechet_distance", min_rows=2)
    b = _embeddings(b, "b", "frechet_distance", min_rows=2)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"frechet_distance: a {a.shape} and b {b.shape} have different embedding sizes D")
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    S_a, S_b = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))  # (D, D)
    d2 = float(((mu_a - mu_b) ** 2).sum() + np.trace(S_a) + np.trace(S_b) - 2.0 * _trace_sqrt_product(S_a, S_b))
    return max(d2, 0.0)


def _trace_sqrt_product(S_a: np.ndarray, S_b: np.ndarray, use_scipy: bool | None = None) -> float:
    """tr((S_a S_b)^(1/2)) for symmetric PSD S_a, S_b: scipy's sqrtm (use_scipy None: when
    installed), or tr((S_a^(1/2) S_b S_a^(1/2))^(1/2)) by symmetric eigendecompositions
    (the same number: the two products are similar matrices)."""
    if use_scipy is None:
        try:
            import scipy.linalg  # noqa: F401  (optional: not a dependency of the project)

            use_scipy = True
        except ImportError:
            use_scipy = False
    if use_scipy:
        import scipy.linalg

        with warnings.catch_warnings():  # small sets (a bootstrap resample) give singular covariances
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            covmean = scipy.linalg.sqrtm(S_a @ S_b)
            if not np.isfinite(covmean).all():  # singular product: regularise, as pytorch-fid does
                eps = 1e-6 * np.eye(len(S_a))
                covmean = scipy.linalg.sqrtm((S_a + eps) @ (S_b + eps))
        return float(np.trace(covmean).real)
    w, V = np.linalg.eigh(S_a)
    sqrt_a = (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T  # S_a^(1/2)
    m = sqrt_a @ S_b @ sqrt_a
    return float(np.sqrt(np.clip(np.linalg.eigvalsh((m + m.T) / 2.0), 0.0, None)).sum())


def m_fid(pred_emb, gt_emb) -> float:
    """M-FID: `frechet_distance` of the L2-normalised (unit-length) embeddings of the
    generated (pred_emb (N, D)) and ground-truth (gt_emb (M, D)) motions. Unitless
    (squared distances on the unit sphere, 0..~4); lower is better, 0 for identical sets.
    Source: UniEgoMotion (REFERENCES.md), with its TMR-style evaluator."""
    pred = _unit_rows(_embeddings(pred_emb, "pred_emb", "m_fid", min_rows=2), "pred_emb", "m_fid")
    gt = _unit_rows(_embeddings(gt_emb, "gt_emb", "m_fid", min_rows=2), "gt_emb", "m_fid")
    if pred.shape[1] != gt.shape[1]:
        raise ValueError(f"m_fid: pred_emb {pred.shape} and gt_emb {gt.shape} have different embedding sizes D")
    return frechet_distance(pred, gt)


def sem_sim(pred_emb, gt_emb) -> float:
    """SemSim: mean over i of cos(gt_i, pred_i) / 2 + 0.5, for matching rows of pred_emb
    and gt_emb (N, D): each generated motion against its own ground truth. Unitless in
    [0, 1]: 1 for identical directions, 0.5 orthogonal, 0 opposite; higher is better.
    Source: UniEgoMotion (REFERENCES.md)."""
    pred = _unit_rows(_embeddings(pred_emb, "pred_emb", "sem_sim"), "pred_emb", "sem_sim")
    gt = _unit_rows(_embeddings(gt_emb, "gt_emb", "sem_sim"), "gt_emb", "sem_sim")
    _same_shape(pred, gt, "pred_emb", "gt_emb", "sem_sim")
    return float(((pred * gt).sum(axis=-1) / 2.0 + 0.5).mean())


def r_precision(
    text_emb, motion_emb, batch: int = R_PRECISION_BATCH, top_k: tuple[int, ...] = (1, 2, 3), seed: int | None = 0
) -> dict[int, float]:
    """R-precision, HumanML3D style: {k: fraction of texts whose own motion ranks in the top k}.

    text_emb, motion_emb: (N, D), row i of each describing the same sample. The pairs
    are shuffled (`seed`; None keeps their order) and split into batches of `batch` (32);
    within a batch each text ranks the batch's motions by cosine similarity (TMR's
    measure; HumanML3D's own evaluator ranks by Euclidean distance of its embeddings).
    Ties count against the match (its rank is the number of motions at least as similar,
    itself excluded), so collapsed, all-equal embeddings score 0, not 1. The last
    N mod `batch` pairs, which do not fill a batch, are dropped, as in HumanML3D's
    evaluation (its loader drops the last incomplete batch). Chance level is k / batch.
    Source: HumanML3D's evaluation (top 1/2/3 over batches of 32); TMR (cosine).
    """
    fn = "r_precision"
    text = _unit_rows(_embeddings(text_emb, "text_emb", fn), "text_emb", fn)
    motion = _unit_rows(_embeddings(motion_emb, "motion_emb", fn), "motion_emb", fn)
    _same_shape(text, motion, "text_emb", "motion_emb", fn)
    if batch < 2:
        raise ValueError(f"{fn}: batch must be at least 2 pairs, got {batch}")
    if text.shape[0] < batch:
        raise ValueError(f"{fn}: text_emb and motion_emb hold {text.shape[0]} pairs, fewer than one batch of {batch}")
    if not top_k or any(not 1 <= int(k) <= batch for k in top_k):
        raise ValueError(f"{fn}: top_k must be ranks between 1 and batch={batch}, got {top_k}")
    order = np.arange(text.shape[0]) if seed is None else np.random.default_rng(seed).permutation(text.shape[0])
    n_batches = text.shape[0] // batch
    idx = order[: n_batches * batch].reshape(n_batches, batch)  # (B, 32)
    sim = np.einsum("bid,bjd->bij", text[idx], motion[idx])  # (B, 32 texts, 32 motions) cosine
    match = np.diagonal(sim, axis1=-2, axis2=-1)[..., None]  # (B, 32, 1)
    rank = (sim >= match).sum(axis=-1) - 1  # (B, 32) motions at least as similar as the match, itself excluded
    return {int(k): float((rank < int(k)).mean()) for k in top_k}


def diversity(emb, n_pairs: int = DIVERSITY_PAIRS, seed: int = 0) -> float:
    """Diversity: mean Euclidean distance between the embeddings of `n_pairs` (300) random
    pairs of distinct samples, in embedding units; higher means more varied motions.

    emb: (N >= 2, D). Pairs (i, j) are drawn uniformly among ordered pairs with i != j
    (`seed`). HumanML3D draws its two index lists independently, so it sometimes pairs a
    sample with itself (distance 0, a downward bias of about 1/N); it also needs N > 300,
    which is not required here. Source: HumanML3D's evaluation (diversity, 300 pairs).
    """
    emb = _embeddings(emb, "emb", "diversity", min_rows=2)
    if n_pairs < 1:
        raise ValueError(f"diversity: n_pairs must be at least 1, got {n_pairs}")
    rng = np.random.default_rng(seed)
    n = emb.shape[0]
    first = rng.integers(0, n, n_pairs)
    second = (first + rng.integers(1, n, n_pairs)) % n  # never the same sample
    return float(np.linalg.norm(emb[first] - emb[second], axis=-1).mean())


# ----------------------------------------------------------------------------- objects and the head

EFFECTOR_JOINTS: dict[str, int] = {
    name: sk.JOINT_INDEX[name]
    for name in ("left_ankle", "right_ankle", "left_foot", "right_foot", "left_wrist", "right_wrist")
}  # joints that touch objects: ankles 7, 8 and toes 10, 11 (kicks, steps), wrists 20, 21 (reaches, grasps)
HEAD_JOINT = sk.JOINT_INDEX["head"]  # 15
OBJECT_CONTACT_THRESHOLD_M = 0.15  # an object-directed motion hits when its effector comes this close


def _finite_joints(joints, name: str, fn: str, min_frames: int = 1) -> np.ndarray:
    joints = _joints(joints, fn, min_joints=1, min_frames=min_frames)  # the message names `joints`
    if not np.isfinite(joints).all():
        raise ValueError(f"{fn}: {name} has {int((~np.isfinite(joints)).sum())} non-finite values (NaN or inf)")
    return joints


def object_contact_error_m(joints, joint_index: int, target_xyz, contact_frame: int | None = None) -> float:
    """Distance, meters, between an effector joint and an object's target point at contact.

    joints: (T, J, 3) world joints (m). joint_index: the effector, see `EFFECTOR_JOINTS`
    (ankles 7/8 or toes 10/11 for a kick or a step onto something, wrists 20/21 for a
    reach or a grasp). target_xyz: (3,) a fixed target, or (T, 3) a moving one, world m.
    contact_frame: the frame of contact when it is known (e.g. the annotated moment of a
    kick); None takes the frame of closest approach, so the error is the minimum
    distance over the clip. 0 when the effector passes through the target.
    Source: the project's object-directed tasks (UniEgoMotion reports none).
    """
    fn = "object_contact_error_m"
    joints = _finite_joints(joints, "joints", fn)
    if joints.ndim != 3:
        raise ValueError(f"{fn}: joints must be one motion (T, J, 3), got {joints.shape}")
    n_frames, n_joints = joints.shape[:2]
    is_index = isinstance(joint_index, (int, np.integer)) and not isinstance(joint_index, bool)
    if not is_index or not 0 <= joint_index < n_joints:
        raise ValueError(f"{fn}: joint_index must be a joint index in [0, {n_joints}), got {joint_index!r}")
    target = np.asarray(target_xyz, np.float64)
    if target.shape not in ((3,), (n_frames, 3)):
        raise ValueError(f"{fn}: target_xyz must be (3,) or (T={n_frames}, 3) world positions in m, got {target.shape}")
    if not np.isfinite(target).all():
        raise ValueError(f"{fn}: target_xyz has non-finite values (NaN or inf)")
    dist = np.linalg.norm(joints[:, joint_index] - target, axis=-1)  # (T,)
    if contact_frame is None:
        return float(dist.min())
    if isinstance(contact_frame, bool) or not isinstance(contact_frame, (int, np.integer)):
        raise ValueError(f"{fn}: contact_frame must be a frame index or None, got {contact_frame!r}")
    if not 0 <= contact_frame < n_frames:
        raise ValueError(f"{fn}: contact_frame {contact_frame} is outside the motion's {n_frames} frames")
    return float(dist[contact_frame])


def object_directed_accuracy(errors_m, threshold_m: float = OBJECT_CONTACT_THRESHOLD_M) -> float:
    """Fraction of object-directed motions whose contact error (`object_contact_error_m`,
    meters) is within `threshold_m` (<=, default 0.15 m). errors_m: (N,) >= 0.
    Unitless in [0, 1]; higher is better. Source: the project's object-directed tasks."""
    fn = "object_directed_accuracy"
    errors = np.asarray(errors_m, np.float64)
    if errors.ndim != 1 or errors.size == 0:
        raise ValueError(f"{fn}: errors_m must be (N>=1,) distances in m, got shape {errors.shape}")
    if not np.isfinite(errors).all() or (errors < 0).any():
        raise ValueError(f"{fn}: errors_m must be finite distances >= 0 m (found NaN, inf or a negative value)")
    if not np.isfinite(threshold_m) or threshold_m <= 0:
        raise ValueError(f"{fn}: threshold_m must be a positive distance in m, got {threshold_m}")
    return float((errors <= threshold_m).mean())


def head_consistency(pred_head_xyz, observed_head_xyz, fps: float = FPS) -> dict[str, float]:
    """How well a generated head follows the observed (egocentric camera) head trajectory.

    pred_head_xyz: (T >= 2, 3) the generated head joint (`HEAD_JOINT`, 15), world m.
    observed_head_xyz: (T, 3) the observed head (device) positions, world m, same frames.
    Returns
    - position_m: mean over frames of |pred_t - observed_t|, meters. The camera sits in
      front of and above the head joint (a mounting offset of ~10 cm), so even a perfect
      body scores about that offset here.
    - velocity_m_per_s: mean over the T - 1 steps of |v_pred - v_observed|, m/s, with
      v = frame difference * fps. A constant mounting offset cancels: a perfect body
      scores 0 (head rotation moves the camera a little relative to the joint).
    Lower is better. Source: the project's egocentric conditioning checks (the head
    trajectory is UniEgoMotion's condition, REFERENCES.md; it reports no such metric)."""
    fn = "head_consistency"
    pred = np.asarray(pred_head_xyz, np.float64)
    obs = np.asarray(observed_head_xyz, np.float64)
    for name, x in (("pred_head_xyz", pred), ("observed_head_xyz", obs)):
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 2:
            raise ValueError(f"{fn}: {name} must be (T>=2, 3) world positions in m, got shape {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"{fn}: {name} has {int((~np.isfinite(x)).sum())} non-finite values (NaN or inf)")
    _same_shape(pred, obs, "pred_head_xyz", "observed_head_xyz", fn)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"{fn}: fps must be a positive number of frames per second, got {fps}")
    velocity_error = np.linalg.norm(np.diff(pred, axis=0) - np.diff(obs, axis=0), axis=-1) * fps  # (T-1,) m/s
    return {
        "position_m": float(np.linalg.norm(pred - obs, axis=-1).mean()),
        "velocity_m_per_s": float(velocity_error.mean()),
    }


# ----------------------------------------------------------------------------- motion descriptors


SWAY_WINDOW_S = 0.3  # motion faster than this (waving, clapping at 1.2-3 Hz) counts as sway
HELD_SPEED_M_S = 0.15  # a raised wrist moving up or down slower than this is held up


def _sway_rms(x: np.ndarray, fps: float, where: np.ndarray | None = None) -> float:
    """(T, D) signal -> RMS norm of x minus its SWAY_WINDOW_S moving average (edges held),
    over the frames `where` is True (all by default; 0 if fewer than SWAY_WINDOW_S of them)."""
    k = max(3, int(round(SWAY_WINDOW_S * fps)) | 1)  # odd
    where = np.ones(len(x), bool) if where is None else where
    if len(x) < k or where.sum() < k:
        return 0.0
    padded = np.pad(x, ((k // 2, k // 2), (0, 0)), mode="edge")
    kernel = np.ones(k) / k
    smooth = np.stack([np.convolve(padded[:, d], kernel, mode="valid") for d in range(x.shape[1])], axis=1)
    return float(np.sqrt(np.mean(np.sum((x - smooth) ** 2, axis=1)[where])))


def motion_descriptors(joints, fps: float = FPS) -> dict[str, float]:
    """A few readable numbers that say what a motion does (to check it follows its prompt).

    joints: (T, >= 22, 3) world z-up, meters. Returns:
      forward_m            pelvis displacement from the first to the last frame along the first
                           frame's heading (hips' across vector rotated to forward), m
      yaw_deg              heading change from the first to the last frame, degrees, left positive,
                           unwrapped over the frames (a turn past 180 degrees keeps its sign)
      pelvis_drop_m        first frame's pelvis height minus its lowest, m (squats, sitting, bending)
      pelvis_rise_m        highest pelvis height minus the first frame's, m (jumps)
      rwrist_raised_s      time the right wrist is above the right shoulder, s (waves, raised hands)
      lwrist_raised_s      the same for the left wrist and shoulder, s
      foot_lift_m          the higher of the two ankles' rise above their lowest point, m (kicks, steps)
      rwrist_sway_m        while the right wrist is held above its shoulder (rising or falling slower
                           than HELD_SPEED_M_S): RMS of its horizontal motion about the shoulder
                           faster than SWAY_WINDOW_S (its position minus a SWAY_WINDOW_S moving
                           average), m (waves: a few cm; a raised hand held still: ~0)
      hands_gap_sway_m     RMS of the wrists' distance minus its SWAY_WINDOW_S moving average, m (claps)
    """
    j = _joints(joints, "motion_descriptors", min_frames=2)
    pelvis = j[:, 0]

    across = j[:, 1] - j[:, 2]  # right hip -> left hip: points to the body's left
    heading = np.unwrap(np.arctan2(-across[:, 0], across[:, 1]))  # forward = across turned -90 deg about z
    h0 = float(heading[0])
    forward = np.array([np.cos(h0), np.sin(h0)])
    yaw = np.degrees(heading[-1] - h0)  # unwrapped: a right turn of 200 degrees is -200, not +160
    ankles = j[:, [7, 8], 2]
    wrist_up_speed = np.abs(np.gradient(j[:, 21, 2] - j[:, 17, 2]) * fps)
    held_up = (j[:, 21, 2] > j[:, 17, 2]) & (wrist_up_speed < HELD_SPEED_M_S)  # raised, not rising or falling
    return {
        "forward_m": float((pelvis[-1, :2] - pelvis[0, :2]) @ forward),
        "yaw_deg": float(yaw),
        "pelvis_drop_m": float(pelvis[0, 2] - pelvis[:, 2].min()),
        "pelvis_rise_m": float(pelvis[:, 2].max() - pelvis[0, 2]),
        "rwrist_raised_s": float((j[:, 21, 2] > j[:, 17, 2]).sum() / fps),
        "lwrist_raised_s": float((j[:, 20, 2] > j[:, 16, 2]).sum() / fps),
        "foot_lift_m": float((ankles.max(axis=0) - ankles.min(axis=0)).max()),
        "rwrist_sway_m": _sway_rms((j[:, 21] - j[:, 17])[:, :2], fps, where=held_up),
        "hands_gap_sway_m": _sway_rms(np.linalg.norm(j[:, 21] - j[:, 20], axis=-1)[:, None], fps),
    }

"""Real jointed recordings (``../shared/data``) as a body model, a recording and true joint angles.

Each loader turns one real recording made by others into what ``capture`` takes and what a
benchmark scores against:

* ``repoimu``: the RepoIMU triple pendulum (three hinges, one unit per link, Vicon truth);
* ``diodem``: the DIODEM five-segment chain (a free root, a ball joint, three hinges, a rigid and a
  foam-mounted unit per segment, optical truth with gaps);
* ``openaxes``: OpenAXES units on a UR5 arm (the forearm ("radius") as a 3-DOF root, the wrist hinge
  to the "carpus"; encoder truth);
* ``broad``: one BROAD trial (one hand-held unit, a 3-DOF root; its two tilt DOFs are scored).

Frames (``docs/conventions.md``): the world is y up.  A reference orientation given in a z-up (ENU)
frame is turned into the world by ``x_w = x, y_w = z, z_w = -y``; RepoIMU's Vicon frame has x up
(``y_w = x, z_w = z, x_w = -y``).  Each segment's frame is the reference body frame rotated by a
constant ``B`` (``R_world_segment = R_world_body B``), chosen so that every hinge axis is one of the
segment frame's x/y/z (``docs/realchains.md``); each unit's fitted mounting is carried by its
``R_segment_unit``.  Where two fitted hinge axes of one segment are not exactly parallel or
perpendicular, the frame cannot make both exact: the misfit (deg) is reported in ``notes``.

Fitting, honestly split in time: everything fitted from data (hinge axes, unit mounting, unit
scale, unit positions, joint centres) uses only the FIRST ``fit_fraction`` of the recording
(default 30 %), and uses the reference orientations (optical/encoder) for it; scores must use only
the rest (:attr:`RealChain.score_mask`).  What is fitted and how:

* hinge axis (in parent and child body frames): principal direction of the rotation vectors of the
  reference's relative rotations;
* unit mounting ``R_body_unit``: Wahba's problem between the unit's gyroscope and the reference's
  angular velocity (the gyroscope is used for this fit only; the estimators read accelerometers);
* unit scale: the median norm of the unit's reading at rest (gyro < 0.1 rad/s) is taken as 1 g;
* unit positions and joint centres: linear least squares of the readings' motion acceleration
  against the reference's angular velocity and acceleration (rotations known, so the specific
  force is linear in every position).  A translating root (DIODEM) enters this fit through its
  markers' acceleration; the model itself has a fixed root (use ``moving_root`` in the model-based
  method), and OpenAXES' root (the forearm, moved by the robot) is taken as not accelerating (the
  tool moves at 0.1 m/s on a circle: about 0.01 g).

Truth: the joint angles of the reference in the model's convention (swing-twist about each hinge's
axis; ``yzx`` Euler angles for a 3-DOF joint, whose first DOF about the vertical is unobservable).
NaN where the reference is missing; scores leave those samples out and count them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation, Slerp

from ..errors import InputFileError
from ..io.tables import AnglesTable, Recording
from ..kinematics.forward import G0_MPS2
from ..model.body import BodyModel

__all__ = ["RealChain", "load_real_chain", "REAL_CHAINS", "SHARED_DATA_DIR", "BALL_AXES"]

SHARED_DATA_DIR = Path(__file__).resolve().parents[4] / "shared" / "data"
"""Default location of the real recordings (``../shared/data`` beside the repository)."""

REAL_CHAINS = ("repoimu", "diodem", "openaxes", "broad")
BALL_AXES = "yzx"
"""Axes of every 3-DOF joint: the first about the (zero-pose) vertical, so a root's heading is the
one DOF that is unobservable."""

R_WORLD_ENU = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
"""ENU (z up) -> world (y up)."""
R_WORLD_XUP = np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]])
"""RepoIMU's Vicon frame (x up) -> world (y up)."""
_E = np.eye(3)
_IDX = {"x": 0, "y": 1, "z": 2}


@dataclass
class RealChain:
    """One real recording ready for capture and scoring.

    model : the fitted body model (fixed root; see ``notes``).
    recording : readings in g (scaled by the fitted unit scale), unit frames.
    truth : reference joint angles (rad) at the recording's times, NaN where the reference is missing.
    fit_end_s : the geometry, mounting and scale were fitted on ``time_s < fit_end_s`` only.
    scored_dofs : DOF names that a benchmark scores (hinges; BROAD: the two tilt DOFs).
    hinge_dofs : the hinge DOFs among them.
    rest : (N,) bool, the reference says the chain is at rest (every gyroscope below 0.1 rad/s).
    notes : limits of the conversion (what the model cannot represent, fit residuals).
    fit : numbers of the fit (axis misfit deg, unit scales, positions, residual in g).
    """

    name: str
    model: BodyModel
    recording: Recording
    truth: AnglesTable
    fit_end_s: float
    scored_dofs: list[str]
    hinge_dofs: list[str]
    rest: np.ndarray
    moving_root: bool = False
    notes: list[str] = field(default_factory=list)
    fit: dict = field(default_factory=dict)
    gyro_radps: np.ndarray | None = None
    """(N, K, 3) the units' gyroscope readings, rad/s, unit frames (the recording carries them only with
    ``load_real_chain(..., with_gyro=True)``)."""

    @property
    def score_mask(self) -> np.ndarray:
        """(N,) samples a score may use: after the fitting part."""
        return self.recording.time_s >= self.fit_end_s


# --------------------------------------------------------------------------- rotation helpers
def _rot(axis: str, a) -> np.ndarray:
    return Rotation.from_rotvec(np.multiply.outer(np.atleast_1d(a), _E[_IDX[axis]])).as_matrix()


def _twist_angle(R: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Swing-twist: the twist angle (rad) of rotations R (N,3,3) about the unit ``axis``."""
    qx = Rotation.from_matrix(R).as_quat()           # x, y, z, w
    return 2.0 * np.arctan2(qx[:, :3] @ axis, qx[:, 3])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _wahba(v_a: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    """R_a_b minimising sum |v_a - R v_b|^2 (Kabsch)."""
    H = v_b.T @ v_a
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, _E[np.argmin(np.abs(a))])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(v / s * np.arctan2(s, c)).as_matrix()


def _interp_rot(t_src, R_src, t_dst):
    """Slerp (N_src,3,3) onto t_dst; NaN where a source neighbour is missing or t_dst is outside."""
    ok = np.isfinite(R_src).all(axis=(1, 2))
    out = np.full((len(t_dst), 3, 3), np.nan)
    idx = np.searchsorted(t_src, t_dst, side="right") - 1
    inside = (idx >= 0) & (idx < len(t_src) - 1)
    idx_c = np.clip(idx, 0, len(t_src) - 2)
    good = inside & ok[idx_c] & ok[idx_c + 1]
    good |= (idx == len(t_src) - 1) & (t_dst == t_src[-1]) & ok[-1]
    if good.any():
        okrows = np.nonzero(ok)[0]
        sl = Slerp(t_src[okrows], Rotation.from_matrix(R_src[okrows]))
        out[good] = sl(np.clip(t_dst[good], t_src[okrows][0], t_src[okrows][-1])).as_matrix()
    return out


def _angular_rates(t, R_w_b):
    """World angular velocity and acceleration (N,3) of rotations R_w_b (N,3,3) by central
    differences, smoothed over 5 samples; NaN where R is missing."""
    n = len(t)
    w = np.full((n, 3), np.nan)
    i = np.arange(1, n - 1)
    Rm, Rp = R_w_b[i - 1], R_w_b[i + 1]
    ok = np.isfinite(Rm).all(axis=(1, 2)) & np.isfinite(Rp).all(axis=(1, 2)) & (t[i + 1] > t[i - 1])
    dR = np.einsum("nji,njk->nik", Rm[ok], Rp[ok])            # R(t-)^T R(t+), body frame
    w_b = Rotation.from_matrix(dR).as_rotvec() / (t[i + 1] - t[i - 1])[ok, None]
    w[i[ok]] = np.einsum("nij,nj->ni", R_w_b[i[ok]], w_b)
    w = _smooth_nan(w, 5)
    al = np.full((n, 3), np.nan)
    dt = t[i + 1] - t[i - 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        al[i] = (w[i + 1] - w[i - 1]) / np.where(dt > 0, dt, np.nan)[:, None]
    return w, _smooth_nan(al, 5)


def _smooth_nan(x, size):
    """Moving mean over ``size`` samples; a window touching a NaN gives NaN."""
    bad = ~np.isfinite(x).all(axis=1)
    y = uniform_filter1d(np.where(bad[:, None], 0.0, x), size, axis=0, mode="nearest")
    b = uniform_filter1d(bad.astype(float), size, mode="nearest") > 0
    y[b] = np.nan
    return y


def _skew(v):
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


# --------------------------------------------------------------------------- the generic builder
@dataclass
class _Seg:
    name: str
    parent: int              # -1: world
    kind: str                # "hinge" | "ball"
    letter: str = "z"        # hinge axis letter in the segment frame


def _build(name: str, t: np.ndarray, R_w_body: np.ndarray, segs: list[_Seg], acc_mps2: np.ndarray,
           gyr_radps: np.ndarray, unit_names: list[str], unit_seg: list[int], fit_fraction: float,
           root_acc_w: np.ndarray | None = None, notes: list[str] | None = None,
           scored: list[str] | None = None) -> RealChain:
    """R_w_body (N,S,3,3) reference body orientations in the world (y up), NaN where missing;
    acc (N,K,3) m/s^2 and gyr (N,K,3) rad/s per unit in the unit frame."""
    notes = list(notes or [])
    n, S = R_w_body.shape[:2]
    K = acc.shape[1] if (acc := acc_mps2) is not None else 0
    fit_end = t[0] + fit_fraction * (t[-1] - t[0])
    fitm = t < fit_end
    okR = np.isfinite(R_w_body).all(axis=(2, 3)).all(axis=1)
    fit_rows = fitm & okR
    if fit_rows.sum() < 50:
        raise InputFileError(f"{name}: fewer than 50 samples with a complete reference in the fitting part")
    fit = {"fit_end_s": float(fit_end), "fit_samples": int(fit_rows.sum()), "axis_misfit_deg": {}}

    # hinge axes in parent and child body frames (rows with a complete reference in the fit part)
    axes_p, axes_c = {}, {}
    for k, s in enumerate(segs):
        if s.kind != "hinge":
            continue
        Rp = np.broadcast_to(np.eye(3), (n, 3, 3)) if s.parent < 0 else R_w_body[:, s.parent]
        Rrel = np.einsum("nji,njk->nik", Rp[fit_rows], R_w_body[fit_rows, k])       # R_P_C
        # R_P_C(t) R_P_C(t0)^T = Rot(a_P, dtheta): rotation vectors along a_P
        r0 = Rrel[len(Rrel) // 2]
        rv = Rotation.from_matrix(Rrel @ r0.T).as_rotvec()
        _, _, Vt = np.linalg.svd(rv, full_matrices=False)
        a_p = Vt[0]
        a_c = r0.T @ a_p
        axes_p[k], axes_c[k] = a_p, a_c

    # reference pose: the first complete sample of the fitting part
    i_ref = int(np.nonzero(fit_rows)[0][0])
    B = [None] * S
    world_heading = np.eye(3)
    for k, s in enumerate(segs):
        children = [c for c, cs in enumerate(segs) if cs.parent == k and cs.kind == "hinge"]
        if s.parent < 0:
            if s.kind == "hinge":
                # world frame's heading chosen so that the root axis' horizontal part is the letter axis
                a_w = axes_p[k]
                e = _E[_IDX[s.letter]]
                h = a_w - a_w[1] * _E[1]
                ang = np.arctan2(np.cross(h, e)[1], h @ e)
                world_heading = _rot("y", ang)[0]               # R_world'_world
                base = R_w_body[i_ref, k].T @ world_heading.T   # R_body_world' at the reference pose
            else:
                base = np.eye(3)
        else:
            base = (R_w_body[i_ref, s.parent].T @ R_w_body[i_ref, k]).T @ B[s.parent] if s.kind == "hinge" \
                else np.eye(3)
        if children:
            c = children[0]
            want = axes_p[c]                       # child's axis in this body's frame
            e2 = _E[_IDX[segs[c].letter]]
            if s.kind == "hinge":
                e1 = _E[_IDX[s.letter]]
                v = base.T @ want
                # rotate about own axis e1 so that e2 lands as near to v as possible
                p_v, p_e = v - (v @ e1) * e1, e2 - (e2 @ e1) * e1
                if np.linalg.norm(p_e) > 1e-6 and np.linalg.norm(p_v) > 1e-6:
                    ang = np.arctan2(np.cross(p_e, p_v) @ e1, p_e @ p_v)
                    base = base @ Rotation.from_rotvec(e1 * ang).as_matrix()
            else:
                base = _min_rotation(base @ e2, want) @ base
        B[k] = base
    for k, s in enumerate(segs):
        if s.kind == "hinge":
            Bp = world_heading.T if s.parent < 0 else B[s.parent]
            e = _E[_IDX[s.letter]]
            # the hinge axis in the parent segment frame, against the letter axis
            a_in_seg = (Bp.T @ axes_p[k]) if s.parent >= 0 else world_heading @ axes_p[k]
            fit["axis_misfit_deg"][s.name] = float(np.degrees(np.arccos(np.clip(abs(a_in_seg @ e), -1, 1))))

    # segment orientations in the (heading-chosen) world, and truth angles
    R_w_seg = np.einsum("ij,nsjk,skl->nsil", world_heading, R_w_body, np.stack(B))
    dof_names, q_truth, joints = [], [], []
    for k, s in enumerate(segs):
        Rp = np.broadcast_to(np.eye(3), (n, 3, 3)) if s.parent < 0 else R_w_seg[:, s.parent]
        bad = ~(np.isfinite(Rp).all(axis=(1, 2)) & np.isfinite(R_w_seg[:, k]).all(axis=(1, 2)))
        Rrel = np.einsum("nji,njk->nik", np.where(bad[:, None, None], np.eye(3), Rp),
                         np.where(bad[:, None, None], np.eye(3), R_w_seg[:, k]))
        if s.kind == "hinge":
            qk = _twist_angle(Rrel, _E[_IDX[s.letter]])[:, None]
            axes = s.letter
        else:
            qk = Rotation.from_matrix(Rrel).as_euler(BALL_AXES.upper())
            axes = BALL_AXES
        qk[bad] = np.nan
        q_truth.append(qk)
        jname = s.name if s.parent >= 0 or s.kind == "hinge" else "root"
        joints.append({"name": f"{s.name}_joint", "parent": "world" if s.parent < 0 else segs[s.parent].name,
                       "segment": s.name, "axes": axes, "origin": [0.0, 0.0, 0.0]})
        if s.kind == "ball":
            # Tait-Bryan angles cover every rotation once with the middle one in [-90, 90] deg: the limits
            # pick that branch (as the truth's decomposition does)
            joints[-1]["limits"] = [[-180.0, 180.0], [-90.0, 90.0], [-180.0, 180.0]]
        dof_names += [f"{s.name}_joint_{i + 1}" for i in range(len(axes))]
        del jname
    q = np.concatenate(q_truth, axis=1)
    q = _wrap(q)          # in (-180, 180] deg: the recordings' joints do not turn further
    # unit mounting (gyro Wahba), scale (rest), on the fitting part only
    w_w = np.full((n, S, 3), np.nan)
    al_w = np.full((n, S, 3), np.nan)
    for k in range(S):
        w_w[:, k], al_w[:, k] = _angular_rates(t, R_w_seg[:, k])
    gyr_norm = np.linalg.norm(gyr_radps, axis=2)
    # at rest: below 0.1 rad/s for 0.3 s around the sample (a swing's turning point is not rest)
    win = max(int(round(0.3 / max(np.median(np.diff(t)), 1e-6))), 1) | 1
    still = uniform_filter1d((gyr_norm < 0.1).astype(float), win, axis=0, mode="nearest") > 0.999
    gyr_norm = np.where(still, gyr_norm, np.maximum(gyr_norm, 0.1))   # not still: never counted as rest
    rest = still.all(axis=1)
    R_seg_unit, scales = [], []
    for u in range(K):
        k = unit_seg[u]
        w_seg = np.einsum("nji,nj->ni", R_w_seg[:, k], w_w[:, k])        # in the segment frame
        m = fit_rows & np.isfinite(w_seg).all(axis=1) & np.isfinite(gyr_radps[:, u]).all(axis=1) \
            & (gyr_norm[:, u] > 0.3)
        # gravity at (near) rest fixes the rotation about an axis the gyroscope alone leaves open (a
        # planar swing turns about one axis only): up in the segment frame against the reading
        mr = fit_rows & (gyr_norm[:, u] < 0.1) & np.isfinite(acc_mps2[:, u]).all(axis=1)
        if mr.sum() < 10:
            mr = fit_rows & (gyr_norm[:, u] <= np.nanpercentile(gyr_norm[fit_rows, u], 10)) \
                & np.isfinite(acc_mps2[:, u]).all(axis=1)
        up_seg = R_w_seg[mr, k, 1, :]                                    # R_w_seg^T y
        a_dir = acc_mps2[mr, u] / np.linalg.norm(acc_mps2[mr, u], axis=1, keepdims=True)
        g_dir = gyr_radps[m, u] / gyr_norm[m, u][:, None]
        wg = np.sqrt(max(len(g_dir), 1) / max(len(a_dir), 1))           # both kinds weigh the same in all
        va = np.concatenate([w_seg[m] / np.linalg.norm(w_seg[m], axis=1, keepdims=True), wg * up_seg])
        vb = np.concatenate([g_dir, wg * a_dir])
        R_seg_unit.append(_wahba(va, vb))
        scales.append(float(np.median(np.linalg.norm(acc_mps2[mr, u], axis=1)) / G0_MPS2))
    f_g = acc_mps2 / (G0_MPS2 * np.array(scales)[None, :, None])
    fit["unit_scale"] = dict(zip(unit_names, scales))
    fit["mounting_deg_from_body_frame"] = {
        unit_names[u]: float(np.degrees(Rotation.from_matrix(B[unit_seg[u]] @ R_seg_unit[u]).magnitude()))
        for u in range(K)}

    # positions: a_unit = a_root + sum_j A_parent(j) R_w_parent o_j + A_k R_w_k p_u, linear in o, p
    A = _skew(al_w) + _skew(w_w) @ _skew(w_w)                      # (n,S,3,3) world
    chain = []
    for k in range(S):
        c, path = k, []
        while c >= 0:
            path.append(c)
            c = segs[c].parent
        chain.append(path[::-1])
    n_o = 3 * (S - 1) if segs[0].parent < 0 else 3 * S
    o_index = {k: 3 * (k - 1) for k in range(1, S)}             # joint centre of segment k>=1 in its parent
    n_par = n_o + 3 * K
    rows_A, rows_b = [], []
    for u in range(K):
        k = unit_seg[u]
        R_wu = R_w_seg[:, k] @ R_seg_unit[u]
        a_meas = G0_MPS2 * (np.einsum("nij,nj->ni", R_wu, f_g[:, u]) - _E[1])
        if root_acc_w is not None:
            a_meas = a_meas - (world_heading @ root_acc_w.T).T
        m = fit_rows & np.isfinite(a_meas).all(axis=1) & np.isfinite(A).all(axis=(1, 2, 3))
        if root_acc_w is not None:
            m &= np.isfinite(root_acc_w).all(axis=1)
        M = np.zeros((int(m.sum()), 3, n_par))
        for c in chain[k][1:]:
            p = segs[c].parent
            M[:, :, o_index[c]:o_index[c] + 3] = A[m, p] @ R_w_seg[m, p]
        M[:, :, n_o + 3 * u:n_o + 3 * u + 3] = A[m, k] @ R_w_seg[m, k]
        rows_A.append(M.reshape(-1, n_par))
        rows_b.append(a_meas[m].reshape(-1))
    Amat, bvec = np.concatenate(rows_A), np.concatenate(rows_b)
    # a small ridge keeps directions the motion does not excite (e.g. along a hinge axis that barely
    # turns) near zero instead of metres away; 1e-3 of the mean curvature moves well-excited ones < 1 mm
    lam = 1e-3 * float(np.mean(np.sum(Amat ** 2, axis=0)))
    sol = np.linalg.solve(Amat.T @ Amat + lam * np.eye(n_par), Amat.T @ bvec)
    fit["position_residual_g"] = float(np.sqrt(np.mean((Amat @ sol - bvec) ** 2)) / G0_MPS2)
    for k in range(1, S):
        joints[k]["origin"] = sol[o_index[k]:o_index[k] + 3].tolist()
    units = [{"name": unit_names[u], "segment": segs[unit_seg[u]].name,
              "position": sol[n_o + 3 * u:n_o + 3 * u + 3].tolist(), "rotation": R_seg_unit[u].tolist()}
             for u in range(K)]
    fit["unit_position_m"] = {units[u]["name"]: units[u]["position"] for u in range(K)}
    fit["joint_origin_m"] = {j["name"]: j["origin"] for j in joints}
    model = BodyModel.build(name, joints, units, source=f"accmocap.experiments.realchains ({name})",
                            description=f"fitted on t < {fit_end:.2f} s of the recording")
    rec = Recording(t - t[0], f_g, unit_names)
    truth = AnglesTable(t - t[0], q, model.dof_names)
    hinge = [f"{s.name}_joint_1" for s in segs if s.kind == "hinge"]
    worst_misfit = max(fit["axis_misfit_deg"].values(), default=0.0)
    if worst_misfit > 0.5:
        notes.append(f"fitted hinge axes are up to {worst_misfit:.1f} deg from the segment frame's axis they "
                     "must lie on (two hinge axes of one segment are not exactly parallel/perpendicular)")
    missing = int((~np.isfinite(q)).any(axis=1).sum())
    if missing:
        notes.append(f"{missing} of {n} samples have no reference (left out of scores, counted)")
    return RealChain(name, model, rec, truth, float(fit_end - t[0]), scored or hinge, hinge, rest,
                     root_acc_w is not None, notes, fit, np.array(gyr_radps, float))


# --------------------------------------------------------------------------- the datasets
def _quat_wxyz_to_R(qw):
    q = np.asarray(qw, float)
    bad = ~np.isfinite(q).all(axis=1) | (np.linalg.norm(np.nan_to_num(q), axis=1) < 0.5)
    R = np.full((len(q), 3, 3), np.nan)
    if (~bad).any():
        R[~bad] = Rotation.from_quat(q[~bad][:, [1, 2, 3, 0]]).as_matrix()
    return R


def _need(path: Path, what: str):
    if not path.exists():
        raise InputFileError(f"{what}: '{path}' does not exist (expected ../shared/data; see its README.md)")


def load_repoimu(root: Path, fit_fraction: float) -> RealChain:
    d = root / "repoimu_pendulum"
    files = [d / f"Pendulum_Test02a_Trial1_Segment_{k}.csv" for k in (1, 2, 3)]
    for f in files:
        _need(f, "RepoIMU")
    # a few values are written with a decimal comma ("-8,00E-05"): read as a decimal point
    data = [np.loadtxt(f, delimiter=";", skiprows=2, converters=lambda v: float(v.replace(",", ".")))
            for f in files]
    t = data[0][:, 0]
    keep = np.concatenate([[True], np.diff(t) > 0])
    # the time column repeats (zero steps): such rows are dropped (Recording needs increasing time)
    keep &= np.maximum.accumulate(t) == t
    keep[1:] &= np.diff(t) > 0
    dropped = int((~keep).sum())
    t = t[keep]
    R_w_body = np.stack([np.einsum("ij,njk->nik", R_WORLD_XUP, _quat_wxyz_to_R(dd[keep, 1:5])) for dd in data], 1)
    acc = np.stack([dd[keep, 5:8] for dd in data], 1)
    gyr = np.stack([dd[keep, 8:11] for dd in data], 1)
    segs = [_Seg("link1", -1, "hinge", "z"), _Seg("link2", 0, "hinge", "z"), _Seg("link3", 1, "hinge", "z")]
    notes = [f"{dropped} rows with a repeated or backward time were dropped (of {len(keep)})",
             "accelerometer sample-and-hold: values change about every fourth row (~25 Hz in ~90 Hz rows)"]
    return _build("repoimu", t, R_w_body, segs, acc, gyr, ["imu1", "imu2", "imu3"], [0, 1, 2], fit_fraction,
                  notes=notes)


def _read_ring_csv(path: Path):
    with open(path) as fh:
        fh.readline()
        fh.readline()
        header = fh.readline().strip().split(",")
    return header, np.genfromtxt(path, delimiter=",", skip_header=3, filling_values=np.nan)  # empty: NaN


def load_diodem(root: Path, fit_fraction: float) -> RealChain:
    d = root / "ring_diodem" / "trial1"
    for f in ("imu_rigid.csv", "imu_nonrigid.csv", "omc.csv"):
        _need(d / f, "DIODEM")
    hr, rig = _read_ring_csv(d / "imu_rigid.csv")
    hn, non = _read_ring_csv(d / "imu_nonrigid.csv")
    ho, omc = _read_ring_csv(d / "omc.csv")
    t = np.arange(len(rig)) / 40.0
    t_omc = np.arange(len(omc)) / 30.0
    col = lambda h, name: h.index(name)  # noqa: E731
    R_w_body, acc, gyr, names, useg = [], [], [], [], []
    for k in range(1, 6):
        qi = [col(ho, f"seg{k}_quat_{c}") for c in "wxyz"]
        Rk = np.einsum("ij,njk->nik", R_WORLD_ENU, _quat_wxyz_to_R(omc[:, qi]))
        R_w_body.append(_interp_rot(t_omc, Rk, t))
    R_w_body = np.stack(R_w_body, 1)
    for tag, h, arr in (("rigid", hr, rig), ("foam", hn, non)):
        for k in range(1, 6):
            acc.append(arr[:, [col(h, f"seg{k}_acc_{c}") for c in "xyz"]])
            gyr.append(arr[:, [col(h, f"seg{k}_gyr_{c}") for c in "xyz"]])
            names.append(f"seg{k}_{tag}")
            useg.append(k - 1)
    order = np.argsort(useg, kind="stable")          # units listed segment by segment
    acc, gyr = np.stack(acc, 1)[:, order], np.stack(gyr, 1)[:, order]
    names, useg = [names[i] for i in order], [useg[i] for i in order]
    # root (seg1) acceleration from its markers' centroid, for the geometry fit only
    mk = np.stack([omc[:, [col(ho, f"seg1_marker{m}_{c}") for c in "xyz"]] for m in range(1, 5)], 1).mean(axis=1)
    p_w = mk @ R_WORLD_ENU.T
    p_i = np.stack([np.interp(t, t_omc, p_w[:, c], left=np.nan, right=np.nan) for c in range(3)], 1)
    p_s = _smooth_nan(p_i, 5)
    a_root = np.full_like(p_s, np.nan)
    dt = 1 / 40.0
    a_root[1:-1] = (p_s[2:] - 2 * p_s[1:-1] + p_s[:-2]) / dt ** 2
    a_root = _smooth_nan(a_root, 5)
    segs = [_Seg("seg1", -1, "ball"), _Seg("seg2", 0, "ball"), _Seg("seg3", 1, "hinge", "x"),
            _Seg("seg4", 2, "hinge", "y"), _Seg("seg5", 3, "hinge", "z")]
    notes = ["the root (seg1) translates by about 1 m: the model's root is fixed; its linear acceleration "
             "is estimated only with the model-based method's moving_root, and enters the geometry fit "
             "through seg1's markers (optical reference)",
             "seg1's joint is the free root's rotation (3 DOF, yzx; its heading about the vertical is unobservable)",
             "optical truth at 30 Hz is slerp-interpolated to the 40 Hz readings"]
    return _build("diodem", t, R_w_body, segs, acc, gyr, names, useg, fit_fraction, root_acc_w=a_root,
                  notes=notes)


def load_openaxes(root: Path, fit_fraction: float) -> RealChain:
    d = root / "openaxes_robot"
    gt = d / "groundtruth" / "robot-circle-100"
    si = d / "synced_imu" / "circle-100"
    for f in (gt / "radius.csv", gt / "carpus.csv", si / "radius_adx.csv", si / "carpus_adx.csv"):
        _need(f, "OpenAXES")
    R_w_body, acc, gyr = [], [], []
    t = None
    for seg in ("radius", "carpus"):
        g = np.loadtxt(gt / f"{seg}.csv", delimiter=",", skiprows=1)
        imu = np.loadtxt(si / f"{seg}_adx.csv", delimiter=",", skiprows=1)
        if t is None:
            t = (g[:, 0] - g[0, 0]) * 1e-6
        # the encoder frame's vertical is unknown a priori: it is found from gravity below
        R_w_body.append(_quat_wxyz_to_R(g[:, 1:5]))
        acc.append(imu[:, 1:4])
        gyr.append(imu[:, 4:7])
    R_enc = np.stack(R_w_body, 1)
    acc, gyr = np.stack(acc, 1), np.stack(gyr, 1)
    # the encoders' world frame: its up is found on the fitting part from the units' mean reading at
    # rest, through the (gyro-fitted) mounting: up_enc = R_enc_body R_body_unit f_unit
    fit_end = t[0] + fit_fraction * (t[-1] - t[0])
    fitm = t < fit_end
    rest = (np.linalg.norm(gyr, axis=2) < 0.05).all(axis=1) & fitm
    ups = []
    for k in range(2):
        w_enc, _ = _angular_rates(t, R_enc[:, k])
        w_b = np.einsum("nji,nj->ni", R_enc[:, k], w_enc)
        m = fitm & np.isfinite(w_b).all(axis=1)
        R_b_u = _wahba(w_b[m], gyr[m, k])
        f = acc[rest, k] / np.linalg.norm(acc[rest, k], axis=1, keepdims=True)
        ups.append(np.einsum("nij,jk,nk->ni", R_enc[rest, k], R_b_u, f))
    up = np.concatenate(ups).mean(axis=0)
    up /= np.linalg.norm(up)
    R_world_enc = _min_rotation(up, _E[1])
    R_w_body = np.einsum("ij,nsjk->nsik", R_world_enc, R_enc)
    segs = [_Seg("radius", -1, "ball"), _Seg("carpus", 0, "hinge", "z")]
    notes = ["the forearm (radius) is moved by the robot: it is the root here (3 DOF, yzx, heading unobservable), "
             "its origin's acceleration (the tool's circle, about 0.01 g) is not modelled",
             "the encoders' vertical was found from the units' readings at rest in the fitting part"]
    return _build("openaxes", t, R_w_body, segs, acc, gyr, ["radius_adx", "carpus_adx"], [0, 1], fit_fraction,
                  notes=notes)


def load_broad(root: Path, fit_fraction: float, trial: str = "05_undisturbed_slow_rotation_with_breaks_B",
               max_rate_hz: float = 100.0) -> RealChain:
    path = root / "broad" / f"{trial}.npz"
    _need(path, "BROAD")
    z = np.load(path)
    rate = float(z["sampling_rate"])
    step = max(int(round(rate / max_rate_hz)), 1)        # decimated (every step-th sample) to ~100 Hz
    acc = np.asarray(z["imu_acc"], float)[::step, None]
    gyr = np.asarray(z["imu_gyr"], float)[::step, None]
    R = np.einsum("ij,njk->nik", R_WORLD_ENU, _quat_wxyz_to_R(np.asarray(z["opt_quat"], float)[::step]))[:, None]
    t = np.arange(len(acc)) * step / rate
    segs = [_Seg("box", -1, "ball")]
    notes = [f"BROAD trial {trial}, every {step}th sample ({rate / step:.1f} Hz)",
             "one unit: the root's heading (DOF 1) is unobservable; DOFs 2-3 (the tilt) are scored"]
    return _build("broad", t, R, segs, acc, gyr, ["imu"], [0], fit_fraction, notes=notes,
                  scored=["box_joint_2", "box_joint_3"])


_LOADERS = {"repoimu": load_repoimu, "diodem": load_diodem, "openaxes": load_openaxes, "broad": load_broad}


def load_real_chain(name: str, root: Path | str | None = None, fit_fraction: float = 0.3,
                    with_gyro: bool = False) -> RealChain:
    """One real chain by name (:data:`REAL_CHAINS`) from ``root`` (default :data:`SHARED_DATA_DIR`).
    ``with_gyro``: the recording also carries the units' gyroscope readings (rad/s, unit frames; the
    same readings the mounting fit used); without it, accelerometers only (as every score so far)."""
    if name not in _LOADERS:
        raise InputFileError(f"unknown real chain '{name}'; choose one of: {', '.join(REAL_CHAINS)}")
    if not (0.05 <= fit_fraction <= 0.8):
        raise InputFileError(f"fit_fraction must be in [0.05, 0.8] (the part of the recording used for "
                             f"fitting the geometry), got {fit_fraction!r}")
    c = _LOADERS[name](Path(root) if root is not None else SHARED_DATA_DIR, fit_fraction)
    if with_gyro:
        r = c.recording
        from dataclasses import replace
        c = replace(c, recording=Recording(r.time_s, r.f_g, list(r.unit_names), c.gyro_radps))
    return c

"""Mounting calibration: each unit's rotation ``R_attach`` on its body segment (seed eq. 27-28).

The unit really sits at ``R_segment_unit @ R_attach``.  With the intrinsics applied, at rest it reads
``f = R_attach^T u`` where ``u = R_segment_unit^T R_world_segment(q)^T up`` is what the nominally
mounted unit would read in the known pose ``q``.  Two kinds of evidence pair a direction known in the
nominal unit frame with the same direction measured in the real unit frame:

* **static poses** (known joint angles, e.g. arm hanging, arm forward): ``u_p <-> f_p``.  One pose
  leaves the rotation about that pose's gravity direction unobservable; poses whose gravity directions
  (seen from the segment) are alike leave it poorly determined.
* **functional motion** about one known joint axis (only that DOF moves, e.g. elbow flexion with the
  upper arm still): every acceleration of a point rotating about a fixed axis -- gravity seen from the
  moving segment, tangential and centripetal -- has a constant component along the axis, so the
  readings lie on a plane whose normal is the axis in the unit frame (the smallest principal axis of the
  readings' scatter).  Pairing it with the axis known in the segment frame recovers the rotation about
  gravity that static poses cannot.

The rotation is the weighted least-squares solution of Wahba's problem
(``scipy.spatial.transform.Rotation.align_vectors``), with a weak prior (``prior_sd_deg``) towards the
nominal mounting so that an unobservable rotation stays nominal instead of following noise.  Its
covariance is the inverse of the information ``sum_i w_i (|v_i|^2 I - v_i v_i^T)`` (small rotations
about the unit's own axes); an axis whose standard deviation exceeds ``unobservable_sd_deg`` is
reported as unobservable (ObservabilityWarning), named by its direction in the segment frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import CalibrationError, ObservabilityWarning, warn
from ..io.tables import AnglesTable, Recording
from ..kinematics.forward import forward_kinematics, joint_rotation
from ..model.body import WORLD, BodyModel
from .reference import ideal_static_readings, reference_stretches
from ..io.calibration import CalibrationResult, utc_now
from .static import true_runs
from ..model.unit_calibration import UnitCalibration

__all__ = ["calibrate_mounting", "functional_stretches", "fit_rotation_axis"]


def _descendant_segments(model: BodyModel, segment: str) -> set[str]:
    out = {segment}
    changed = True
    while changed:
        changed = False
        for j in model.joints:
            if j.parent in out and j.segment not in out:
                out.add(j.segment)
                changed = True
    return out


def _dof_axis_world(model: BodyModel, q: np.ndarray, dof: int) -> np.ndarray:
    """World direction (N, 3) of the axis of flat DOF index ``dof`` at angles ``q`` (N, ndof)."""
    segs = forward_kinematics(model, q)
    for j in model.joints:
        if j.dof_slice.start <= dof < j.dof_slice.stop:
            k = dof - j.dof_slice.start
            n = len(q)
            R = np.broadcast_to(np.eye(3), (n, 3, 3)) if j.parent == WORLD else segs[j.parent].R_world_segment
            R = R @ j.R_parent_axes            # the axes frame (identity for a joint about coordinate axes)
            if k > 0:
                sub = type(j)(j.name, j.parent, j.segment, j.origin_m, j.axes[:k], None, 0)
                R = R @ joint_rotation(sub, q[:, j.dof_slice][:, :k])
            return R[:, :, "xyz".index(j.axes[k])], j
    raise CalibrationError(f"DOF index {dof} is not in model '{model.name}'")


def functional_stretches(model: BodyModel, q: np.ndarray, moving: np.ndarray, *, min_range_deg: float = 20.0,
                         still_deg: float = 0.5, min_samples: int = 20):
    """Runs of samples in which exactly one DOF moves (range >= min_range_deg) and the others stay within
    ``still_deg``.  ``moving`` (N,) marks samples outside static stretches.  Returns (start, stop, dof) list."""
    out = []
    for a, b in true_runs(moving):
        if b - a < min_samples:
            continue
        rng = np.degrees(q[a:b].max(axis=0) - q[a:b].min(axis=0))
        big = np.flatnonzero(rng >= min_range_deg)
        # a real motion, not a jump between two poses: the angle changes at most samples
        changing = np.mean(np.abs(np.diff(q[a:b, big[0]])) > 1e-9) if len(big) == 1 else 0.0
        if len(big) == 1 and changing >= 0.5 and np.all(np.delete(rng, big[0]) <= still_deg):
            out.append((int(a), int(b), int(big[0])))
    return out


def fit_rotation_axis(f: np.ndarray):
    """Plane fit of readings (N, 3): unit normal (3,), its sd in radians, and the sweep (deg) it saw.

    The normal is the eigenvector of the readings' covariance with the smallest eigenvalue.
    """
    c = np.cov(np.asarray(f, float).T)
    lam, vec = np.linalg.eigh(c)
    n = vec[:, 0]
    sd = float(np.sqrt(max(lam[0], 0.0) / max(lam[1], 1e-300) / len(f)))
    e1 = vec[:, 2]
    e2 = np.cross(n, e1)
    phi = np.unwrap(np.arctan2(f @ e2, f @ e1))
    spread = float(np.degrees(phi.max() - phi.min()))
    return n, max(sd, 1e-6), spread


def calibrate_mounting(model: BodyModel, recording: Recording, reference: AnglesTable, calibration=None, *,
                       window_s: float = 0.5, min_s: float = 1.0, tol_g: float | None = None,
                       functional: bool = True, prior_sd_deg: float = 30.0,
                       unobservable_sd_deg: float = 5.0) -> CalibrationResult:
    """Each unit's ``R_attach`` with its uncertainty from static poses (and functional motions).

    Parameters
    ----------
    model : the body model with the units as nominally mounted.
    recording : readings (N, K, 3) in g; ``reference``: the known joint angles over time.
    calibration : optional object with ``apply_intrinsics`` (from :func:`load_calibrations`), applied first.
    functional : also use stretches in which one DOF moves alone (see the module docstring).
    """
    recording.check_against(model, "mounting recording")
    f_all = recording.f_g if calibration is None else calibration.apply_intrinsics(recording.f_g, recording.unit_names)
    rec = Recording(recording.time_s, f_all, recording.unit_names)
    stretches, q_p = reference_stretches(model, rec, reference, window_s=window_s, min_s=min_s, tol_g=tol_g)
    if not stretches:
        raise CalibrationError("found no static stretch with known joint angles in the mounting recording; hold "
                               "each pose still for at least 1 s")
    u_all = ideal_static_readings(model, q_p)           # (P, K, 3) nominal-frame ideal readings
    norms = np.linalg.norm(np.array([s.mean_g for s in stretches]), axis=2)       # (P, K)
    off = np.abs(norms - 1.0).max(axis=0)
    for k in np.flatnonzero(off > 0.02):
        warn(f"unit {model.unit_names[k]} reads |f| up to {1 + off[k]:.3f} g (or down to {1 - off[k]:.3f}) at rest "
             f"{'after the given intrinsics' if calibration is not None else 'without intrinsics'}: bias/scale "
             "errors bias the mounting estimate; calibrate the intrinsics first (calibration=)", ObservabilityWarning)
    P = len(stretches)
    # functional stretches: one DOF moving alone
    func = []
    if functional:
        idx = [reference.dof_names.index(n) for n in model.dof_names]
        q = np.column_stack([np.interp(rec.time_s, reference.time_s, reference.q_rad[:, i]) for i in idx])
        moving = np.ones(len(rec), bool)
        for s in stretches:
            moving[s.start:s.stop] = False
        func = functional_stretches(model, q, moving, min_samples=max(20, int(round(min_s * rec.rate_hz))))
    date = utc_now()
    prior_w = 1.0 / np.radians(prior_sd_deg) ** 2
    units, warns, rep = {}, [], {}
    for k, unit in enumerate(model.units):
        a_nom, b_meas, w, kinds = [], [], [], []
        for p, s in enumerate(stretches):
            fm = s.mean_g[k]
            sig = max(float(np.sqrt(np.mean(s.sd_g[k] ** 2))), 1e-5) / np.sqrt(s.n)   # rad, direction noise
            a_nom.append(u_all[p, k] / np.linalg.norm(u_all[p, k]))
            b_meas.append(fm / np.linalg.norm(fm))
            w.append(1.0 / sig ** 2)
            kinds.append(("pose", p))
        moved_by = []
        for (a, b, dof) in func:
            axis_w, joint = _dof_axis_world(model, q[a:b], dof)
            if unit.segment not in _descendant_segments(model, joint.segment):
                continue
            segs = forward_kinematics(model, q[a:b])
            R_ws = segs[unit.segment].R_world_segment
            axis_s = np.einsum("nji,nj->ni", R_ws, axis_w).mean(axis=0)       # constant in the segment frame
            axis_u = unit.R_segment_unit.T @ (axis_s / np.linalg.norm(axis_s))  # nominal unit frame
            n, sd, sweep = fit_rotation_axis(f_all[a:b, k])
            if sweep < 10.0:
                continue
            if n @ axis_u < 0:
                n = -n
            a_nom.append(axis_u)
            b_meas.append(n)
            w.append(1.0 / sd ** 2)
            kinds.append(("functional", model.dof_names[dof]))
            moved_by.append({"dof": model.dof_names[dof], "samples": [a, b], "sweep_deg": sweep,
                             "axis_sd_deg": float(np.degrees(sd))})
        A = np.array(a_nom)
        B = np.array(b_meas)
        W = np.array(w)
        # prior: the nominal frame's axes, weakly
        A_all = np.vstack([A, np.eye(3)])
        B_all = np.vstack([B, np.eye(3)])
        W_all = np.r_[W, np.full(3, prior_w)]
        C, _ = Rotation.align_vectors(B_all, A_all, weights=W_all)          # B ~ C A, C = R_attach^T
        Rt = C.as_matrix()
        R_attach = Rt.T
        V = A_all @ Rt.T                                                       # predicted, unit frame
        H = sum(wi * (np.dot(v, v) * np.eye(3) - np.outer(v, v)) for wi, v in zip(W_all, V))
        cov = np.linalg.inv(H)                                                # rad^2, about the unit's axes
        lam, vec = np.linalg.eigh(cov)
        sd_deg = np.degrees(np.sqrt(np.diag(cov)))
        unit_warn = []
        unobs = []
        for i in np.flatnonzero(np.degrees(np.sqrt(lam)) > unobservable_sd_deg):
            d_seg = unit.R_segment_unit @ R_attach @ vec[:, i]
            d_seg = np.round(d_seg * np.sign(d_seg[np.argmax(np.abs(d_seg))]), 4) + 0.0
            unobs.append({"axis_segment": d_seg.round(4).tolist(), "sd_deg": float(np.degrees(np.sqrt(lam[i])))})
            msg = (f"unit {unit.name}: the rotation about segment '{unit.segment}' axis {(np.round(d_seg, 3) + 0.0).tolist()} "
                   f"is unobservable from these poses (sd {np.degrees(np.sqrt(lam[i])):.1f} deg; kept at the nominal "
                   "mounting): the poses tilt the segment alike. Add a pose that tilts it >= 30 deg differently, or a "
                   "motion about one known joint axis (functional calibration)")
            warn(msg, ObservabilityWarning)
            unit_warn.append(msg)
        pred = V[:len(A)]
        ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", pred / np.linalg.norm(pred, axis=1, keepdims=True),
                                                     B), -1, 1)))
        per_pose = [{"pose_deg": np.degrees(q_p[p]).round(4).tolist(), "residual_deg": float(ang[i])}
                    for i, (kind, p) in enumerate(kinds) if kind == "pose"]
        per_func = [{"dof": p, "residual_deg": float(ang[i])} for i, (kind, p) in enumerate(kinds)
                    if kind == "functional"]
        residuals = {"per_pose": per_pose, "functional": per_func, "max_deg": float(ang.max()),
                     "poses": P, "functional_motions": len(per_func)}
        std = {"rotation_sd_deg_about_unit_axes": sd_deg.tolist(),
               "rotation_cov_rad2": cov.tolist(), "unobservable": unobs}
        units[unit.name] = UnitCalibration(name=unit.name, R_attach=R_attach, method="mounting", date_utc=date,
                                           residuals=residuals, std_errors=std, warnings=tuple(unit_warn))
        warns += unit_warn
        rep[unit.name] = {"rpy_deg": Rotation.from_matrix(R_attach).as_euler("ZYX", degrees=True)[::-1].tolist(),
                          "sd_deg": sd_deg.tolist(), "max_residual_deg": residuals["max_deg"],
                          "functional": moved_by, "unobservable": unobs}
    report = {"poses": P, "poses_deg": np.degrees(q_p).round(4).tolist(), "functional_stretches":
              [{"dof": model.dof_names[d], "samples": [a, b]} for a, b, d in func], "units": rep}
    return CalibrationResult("mounting", units, report, warns)

"""Seed Table 1 (section III, Fig. 4): two units on the last frame of a 2-DOF link, static samples at
[0, 0], [20, 0] and [50, 0] deg; variance of alpha and beta for unit A alone, unit B alone, and fused.

The units' white noise is chosen so that a single unit's variances resemble the paper's: a
non-negative least-squares fit (relative residuals) of the linearised variances (below) to the paper's six single-unit
figures per unit.  At a pose ``[alpha, 0]`` with diagonal ``Q = diag(sx^2, sy^2, sz^2)`` (g^2) the
seed's eq. 10-11 give, to first order,

    var(alpha) = cos^2(alpha) sx^2 + sin^2(alpha) sy^2,    var(beta) = sz^2 / cos^2(alpha)   (rad^2)

and the two estimates are uncorrelated, so the best any fusion of the two independent units can do
is the bound ``1 / (1/vA + 1/vB)`` per angle.  The paper's printed fused figures lie below that
bound (see ``docs/fusion.md``); correct software reproduces the bound, not the printed numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.optimize import nnls

from ..methods.gravity import GravityMethod

# the seed's Table 1 is about the noise: the gravity method's sd from the noise alone (no motion
# variance, no mounting prior), which is what the table compares with the scatter
NOISE_ONLY = dict(motion_tau_s=0.0, mounting_sd_deg=0.0)
from ..fuse.fusion import MODES
from ..model.load import load_model
from ..simulate.errors import UnitErrors
from ..simulate.motions import PiecewiseStaticMotion
from ..simulate.simulator import simulate

__all__ = ["PAPER_TABLE1_DEG2", "POSES_DEG", "paper_noise_sd_g", "linearised_variances_rad2", "run_table1",
           "format_table1", "write_table1"]

POSES_DEG = [(0.0, 0.0), (20.0, 0.0), (50.0, 0.0)]

PAPER_TABLE1_DEG2 = {
    # pose: (A alpha, A beta, B alpha, B beta, fused alpha, fused beta), the paper's units (deg^2)
    (0.0, 0.0): (0.0187, 0.0228, 0.0244, 0.0397, 0.0102, 0.0119),
    (20.0, 0.0): (0.0227, 0.0338, 0.0301, 0.0774, 0.0118, 0.0195),
    (50.0, 0.0): (0.0655, 0.0933, 0.0828, 0.2662, 0.0184, 0.0509),
}


def linearised_variances_rad2(alpha_rad, sd_g) -> tuple[np.ndarray, np.ndarray]:
    """First-order var(alpha), var(beta) in rad^2 at poses ``[alpha, 0]`` for per-axis noise sd (3,) in g."""
    a = np.asarray(alpha_rad, float)
    sx, sy, sz = np.asarray(sd_g, float)
    return np.cos(a) ** 2 * sx ** 2 + np.sin(a) ** 2 * sy ** 2, sz ** 2 / np.cos(a) ** 2


def paper_noise_sd_g() -> dict[str, np.ndarray]:
    """Per-axis noise sd (3,) in g for units A and B, fitted (NNLS on variances) to the paper's figures."""
    out = {}
    a = np.radians([p[0] for p in POSES_DEG])
    for u, col in (("A", 0), ("B", 2)):
        rows, rhs = [], []
        for k, p in enumerate(POSES_DEG):
            va, vb = PAPER_TABLE1_DEG2[p][col:col + 2]
            rows.append([np.cos(a[k]) ** 2, np.sin(a[k]) ** 2, 0.0])
            rhs.append(np.radians(np.sqrt(va)) ** 2)
            rows.append([0.0, 0.0, 1.0 / np.cos(a[k]) ** 2])
            rhs.append(np.radians(np.sqrt(vb)) ** 2)
        A, y = np.array(rows), np.array(rhs)
        x, _ = nnls(A / y[:, None], np.ones_like(y))        # relative residuals: every figure counts alike
        out[u] = np.sqrt(x)
    return out


def run_table1(samples: int = 1000, seed: int = 0, sd_g: dict | None = None) -> dict:
    """Simulate the set-up and measure every variance; returns plain data (deg^2).

    ``samples`` static samples per pose (the paper: 1000); ``sd_g``: unit -> per-axis noise sd (3,) in g
    (default :func:`paper_noise_sd_g`).  Each unit's ``Q`` is given to the method as the true
    ``diag(sd^2)`` (the pipeline would estimate it from these static stretches; see docs/fusion.md).
    """
    model = load_model("link2dof")
    sd_g = paper_noise_sd_g() if sd_g is None else {k: np.asarray(v, float) for k, v in sd_g.items()}
    errs = [UnitErrors(noise_sd_g=sd_g[u]) for u in model.unit_names]
    motion = PiecewiseStaticMotion(np.radians(np.array(POSES_DEG)), hold_s=samples / 100.0)
    sim = simulate(model, motion, duration_s=len(POSES_DEG) * samples / 100.0, rate_hz=100.0, errors=errs, seed=seed)
    pose_idx = motion.pose_index(sim.recording.time_s)
    Q = {u: np.diag(sd_g[u] ** 2) for u in model.unit_names}
    f, n = sim.recording.f_g, len(sim.recording)
    est = {}
    for name, units in (("A", [0]), ("B", [1])):
        sub = model.replace_units([{k: v for k, v in model.to_dict()["units"][i].items()} for i in units])
        m = GravityMethod(sub, noise_cov_g2={sub.unit_names[0]: Q[sub.unit_names[0]]}, **NOISE_ONLY)
        est[name] = m.step(m.init_state(), sim.recording.time_s, f[:, units], np.ones((n, 1), bool))[0]
    for mode in MODES:
        m = GravityMethod(model, noise_cov_g2=Q, fusion=mode, **NOISE_ONLY)
        est[mode] = m.step(m.init_state(), sim.recording.time_s, f, np.ones((n, 2), bool))[0]
    rows = []
    for k, pose in enumerate(POSES_DEG):
        sel = pose_idx == k
        true = np.radians(np.array(pose))
        lin = {u: linearised_variances_rad2(true[0], sd_g[u]) for u in ("A", "B")}
        paper = PAPER_TABLE1_DEG2[pose]
        for d, dof in enumerate(("alpha", "beta")):
            var = {key: float(np.var(np.degrees(o.q_rad[sel, d]), ddof=1)) for key, o in est.items()}
            sd_rep = {key: float(np.degrees(np.sqrt(np.mean(o.sd_rad[sel, d] ** 2)))) ** 2 for key, o in est.items()}
            vA, vB = var["A"], var["B"]
            tA, tB = (np.degrees(np.sqrt(lin[u][d])) ** 2 for u in ("A", "B"))
            pA, pB, pF = paper[d], paper[2 + d], paper[4 + d]
            rows.append({
                "pose_deg": list(pose), "dof": dof, "samples": int(sel.sum()),
                "var_A": vA, "var_B": vB,
                "var_fused_measurement": var["measurement"], "var_fused_information": var["information"],
                "bound_empirical": 1.0 / (1.0 / vA + 1.0 / vB),
                "var_A_theory": float(tA), "var_B_theory": float(tB), "bound_theory": float(1.0 / (1.0 / tA + 1.0 / tB)),
                "reported_var_fused_measurement": sd_rep["measurement"],
                "reported_var_fused_information": sd_rep["information"],
                "rel_mc_se": float(np.sqrt(2.0 / (sel.sum() - 1))),
                "paper_A": pA, "paper_B": pB, "paper_fused": pF, "paper_bound": 1.0 / (1.0 / pA + 1.0 / pB),
            })
    return {"experiment": "seed Table 1", "units": "deg^2", "samples_per_pose": int(samples), "seed": seed,
            "noise_sd_mg": {u: (sd_g[u] * 1e3).tolist() for u in sd_g}, "rows": rows}


def format_table1(result: dict) -> str:
    lines = [f"seed Table 1: variances in deg^2, {result['samples_per_pose']} static samples per pose "
             f"(relative MC standard error of a variance ~{100 * result['rows'][0]['rel_mc_se']:.1f} %)",
             "noise sd per axis [mg]: " + "; ".join(f"{u} " + ", ".join(f"{x:.2f}" for x in v)
                                                   for u, v in result["noise_sd_mg"].items()),
             f"{'pose':>8s} {'dof':>5s} | {'A':>7s} {'B':>7s} {'fused':>7s} {'f.info':>7s} {'bound':>7s} "
             f"{'theory':>7s} {'fused/bd':>8s} | {'paper A':>7s} {'paper B':>7s} {'p.fused':>7s} {'p.bound':>7s}"]
    for r in result["rows"]:
        lines.append(
            f"{'[%g,%g]' % tuple(r['pose_deg']):>8s} {r['dof']:>5s} | {r['var_A']:7.4f} {r['var_B']:7.4f} "
            f"{r['var_fused_measurement']:7.4f} {r['var_fused_information']:7.4f} {r['bound_empirical']:7.4f} "
            f"{r['bound_theory']:7.4f} {r['var_fused_measurement'] / r['bound_theory']:8.3f} | {r['paper_A']:7.4f} "
            f"{r['paper_B']:7.4f} {r['paper_fused']:7.4f} {r['paper_bound']:7.4f}")
    lines.append("fused: measurement-level (default); f.info: information-level (seed eq. 18-19); bound: "
                 "1/(1/vA+1/vB) from the measured vA, vB; theory: the same from the linearised variances.")
    lines.append("Every paper fused figure is below its paper bound: impossible for two independent unbiased "
                 "units (docs/fusion.md).")
    return "\n".join(lines)


def write_table1(result: dict, out_dir: str | Path) -> dict[str, Path]:
    """Write ``table1.csv`` (one row per pose and angle) and ``table1.json``; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cols = [k for k in result["rows"][0] if k != "pose_deg"]
    lines = ["alpha_pose_deg,beta_pose_deg," + ",".join(f"{c}_deg2" if c.startswith(("var", "bound", "paper",
                                                                                         "reported")) else c
                                                      for c in cols)]
    for r in result["rows"]:
        lines.append(",".join([f"{r['pose_deg'][0]:g}", f"{r['pose_deg'][1]:g}"]
                              + [r[c] if isinstance(r[c], str) else f"{r[c]:.6g}" for c in cols]))
    paths = {"csv": out / "table1.csv", "json": out / "table1.json"}
    paths["csv"].write_text("\n".join(lines) + "\n")
    paths["json"].write_text(json.dumps(result, indent=2))
    return paths

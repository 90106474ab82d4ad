"""Which fusion wins, and when: measurement-level (combine readings, solve once) against
information-level (seed eq. 18-19: solve per unit, combine angles), on noise-only units at rest.

For each scenario: the empirical variance of each angle (deg^2) over N samples, the ratio
information / measurement, and the coverage of +-1.96 reported sd (ideal 95 %).

    PYTHONPATH=src python benchmarks/compare_fusion_modes.py [--samples 40000]
"""

from __future__ import annotations

import argparse

import numpy as np

from accmocap.methods.gravity import GravityMethod
from accmocap.kinematics import sensor_model
from accmocap.model.body import BodyModel
from accmocap.report.metrics import angle_error_rad

ROTS = [np.eye(3), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
        [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]]


def link(k, turned):
    units = [dict(name=f"u{i}", segment="link", position=[0.0, -0.1 * (i + 1), 0.0],
                  rotation=ROTS[i] if turned else np.eye(3)) for i in range(k)]
    return BodyModel.build("link", [dict(name="joint", parent="world", segment="link", origin=[0, 0, 0], axes="zx",
                                         limits=[[-90, 90], [-180, 180]])], units)


def rand_cov(rng, lo, hi):
    U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return (U * (rng.uniform(lo, hi, 3) * 1e-3) ** 2) @ U.T


def scenario(name, model, covs, pose_deg, n, rng):
    q = np.repeat(np.radians([pose_deg]), n, axis=0)
    z = np.zeros_like(q)
    f = sensor_model(model, q, z, z).f_unit_g.copy()
    for k, u in enumerate(model.unit_names):
        f[:, k] += rng.standard_normal((n, 3)) @ np.linalg.cholesky(covs[u]).T
    res = {}
    for mode in ("measurement", "information"):
        m = GravityMethod(model, noise_cov_g2=covs, fusion=mode, motion_tau_s=0.0, mounting_sd_deg=0.0)   # noise only
        out, _ = m.step(m.init_state(), np.arange(n) * 0.01, f, np.ones((n, len(covs)), bool))
        err = angle_error_rad(out.q_rad, q)
        res[mode] = (np.var(np.degrees(err), axis=0), np.mean(np.abs(err) <= 1.96 * out.sd_rad, axis=0),
                     np.mean(np.degrees(err), axis=0))
    for d, dof in enumerate(("alpha", "beta")):
        vm, vi = res["measurement"][0][d], res["information"][0][d]
        print(f"{name:38s} {dof:>5s} {vm:10.4g} {vi:10.4g} {vi / vm:7.3f} "
              f"{100 * res['measurement'][1][d]:6.1f} {100 * res['information'][1][d]:6.1f} "
              f"{res['measurement'][2][d]:+8.3f} {res['information'][2][d]:+8.3f}")


def coverage_table(n, rng):
    """Coverage of +-1.96 reported sd for 1, 2, 4 turned units with full random Q (2-8 mg), several poses."""
    poses = [(0.0, 0.0), (30.0, -40.0), (-60.0, 120.0), (84.0, 30.0), (88.0, 30.0)]
    print(f"\ncoverage of +-1.96 sd [%], default (measurement) fusion, {n} samples per cell "
          f"(binomial SE {100 * np.sqrt(0.95 * 0.05 / n):.2f} points); alpha / beta")
    print(f"{'units':>5s} " + " ".join(f"{str(list(p)):>16s}" for p in poses))
    for k in (1, 2, 4):
        model = link(k, True)
        covs = {u: rand_cov(rng, 2.0, 8.0) for u in model.unit_names}
        q = np.repeat(np.radians(poses), n, axis=0)
        z = np.zeros_like(q)
        f = sensor_model(model, q, z, z).f_unit_g.copy()
        for i, u in enumerate(model.unit_names):
            f[:, i] += rng.standard_normal((len(q), 3)) @ np.linalg.cholesky(covs[u]).T
        m = GravityMethod(model, noise_cov_g2=covs, motion_tau_s=0.0, mounting_sd_deg=0.0)   # noise only
        out, _ = m.step(m.init_state(), np.arange(len(q)) * 0.01, f, np.ones((len(q), k), bool))
        inside = np.abs(angle_error_rad(out.q_rad, q)) <= 1.96 * out.sd_rad
        cells = []
        for p in range(len(poses)):
            c = 100 * inside[p * n:(p + 1) * n].mean(axis=0)
            cells.append(f"{c[0]:7.2f} /{c[1]:6.2f}")
        print(f"{k:5d} " + " ".join(f"{c:>16s}" for c in cells))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=40_000)
    args = ap.parse_args()
    n = args.samples
    rng = np.random.default_rng(1)
    se = np.sqrt(2 / n)
    print(f"{n} samples per scenario; relative MC standard error of a variance {100 * se:.2f} %, "
          f"of a coverage {100 * np.sqrt(0.95 * 0.05 / n):.2f} points")
    print(f"{'scenario':38s} {'dof':>5s} {'var meas':>10s} {'var info':>10s} {'info/m':>7s} "
          f"{'cov m%':>6s} {'cov i%':>6s} {'bias m':>8s} {'bias i':>8s}   (deg^2, %, deg)")
    diag = {"u0": np.diag([2.3, 5.3, 2.9]) ** 2 * 1e-6, "u1": np.diag([2.6, 6.0, 4.0]) ** 2 * 1e-6}
    scenario("Table 1 set-up [50,0], diagonal Q", link(2, False), diag, [50.0, 0.0], n, rng)
    iso = {f"u{i}": np.eye(3) * (s * 1e-3) ** 2 for i, s in enumerate([3.0, 5.0, 4.0, 6.0])}
    scenario("4 units, isotropic Q [30,-40]", link(4, True), iso, [30.0, -40.0], n, rng)
    full = {f"u{i}": rand_cov(rng, 2.0, 12.0) for i in range(4)}
    scenario("4 turned units, anisotropic Q [30,-40]", link(4, True), full, [30.0, -40.0], n, rng)
    scenario("2 units 1 mg / 20 mg, full Q [20,60]", link(2, True),
             {"u0": rand_cov(rng, 0.5, 1.5), "u1": rand_cov(rng, 10, 30)}, [20.0, 60.0], n, rng)
    five = {"u0": np.eye(3) * 25e-6, "u1": np.eye(3) * 25e-6}
    scenario("near singular [86,30], 5 mg", link(2, True), five, [86.0, 30.0], n, rng)
    scenario("near singular [89,30], 5 mg", link(2, True), five, [89.0, 30.0], n, rng)
    big = {"u0": np.eye(3) * 0.05 ** 2, "u1": np.eye(3) * 0.08 ** 2}
    scenario("large noise 50/80 mg [60,0]", link(2, True), big, [60.0, 0.0], n, rng)
    coverage_table(n, rng)


if __name__ == "__main__":
    main()

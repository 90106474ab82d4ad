"""The figures of docs/model-based.md, "Free root translation": the walk of tests/test_free_root.py
(a free pelvis bobbing and swaying), captured by the model-based method with its defaults, seeds 1-4.

    PYTHONPATH=src python benchmarks/free_root_walk.py [SEED ...]

Per seed and world axis (x, y = vertical, z): the coverage of +-1.96 sd and the RMSE against the
documented quantity ``H(s) t`` (the true translation through the third-order high-pass of the leaky
integration, computed with scipy's lsim from the analytic root acceleration), the mean sd, the RMSE of
the error against the raw truth high-passed at 0.25 Hz (zero phase), and the pelvis tilt RMSE."""

import sys
import warnings
from pathlib import Path

import numpy as np
from scipy import signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import test_free_root as T  # noqa: E402

from accmocap import capture, simulate  # noqa: E402


def main(seeds):
    m, motion = T._model(), T.Walk()
    tau = 2.0                                    # translation_tau_s, the default
    G = ([tau, 0.0], np.polymul([tau, 1.0], np.polymul([1.0, 1 / tau], [1.0, 1 / tau])))
    b, a = signal.butter(4, 0.25, "highpass", fs=100.0)
    for seed in seeds:
        sim = simulate(m, motion, duration_s=20.0, rate_hz=100.0, errors=T.NOISE, seed=seed)
        t = sim.recording.time_s
        p_true, a_true = motion.root(t)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = capture(m, sim.recording, method="model", noise_cov_g2=T._noise(m))
        est, sd = T._translation(res.angles, m), T._translation(res.angles, m, sd=True)
        h = np.column_stack([signal.lsim(G, a_true[:, k], t)[1] for k in range(3)])
        late = t >= 3.0
        err = (est - h)[late]
        e_hp = signal.filtfilt(b, a, est - p_true, axis=0)[late]
        q = np.degrees(res.angles.q_rad - sim.truth.q_rad)[late][:, 1:3]
        cm = lambda x: np.round(100 * x, 2)  # noqa: E731
        print(f"seed {seed}: coverage {np.round((np.abs(err) <= 1.96 * sd[late]).mean(0), 3)}, "
              f"RMSE vs H(s)t {cm(np.sqrt((err ** 2).mean(0)))} cm, mean sd {cm(sd[late].mean(0))} cm, "
              f"high-passed RMSE vs raw {cm(np.sqrt((e_hp ** 2).mean(0)))} cm, truth RMS "
              f"{cm(np.sqrt((p_true[late] ** 2).mean(0)))} cm, pelvis tilt RMSE {np.round(np.sqrt((q ** 2).mean(0)), 2)} deg")


if __name__ == "__main__":
    main([int(s) for s in sys.argv[1:]] or [1, 2, 3, 4])

"""The IMU bench estimator (enuvo_gen/identify/imu.py) on logs simulated here, independently of its equations.

The readings are gravity's reaction turned into the sensor's axes by a rotation matrix (the body's pose plus the
mount), scaled, biased and with white noise; the estimator fits the linear form of imu.py's docstring. Each 95 %
interval must hold the truth in at least 18 of 20 noise seeds; an estimator broken on purpose (a bias dropped, a
pose's sign flipped) must not.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from enuvo_gen.identify import imu
from enuvo_gen.identify.errors import IdentificationError, LogError
from enuvo_gen.identify.log import EXPERIMENT_ORDER, Log

RATE = 1000.0
G = 9.81
TRUTH = {"mount": math.radians(2.0), "acc_scale": 1.01, "acc_x_bias": 0.05, "acc_z_bias": -0.08,
         "gyro_bias": math.radians(1.0)}
# what atan2(-a_x, a_z) reads at the upright: the rotation's angle and the biases' shift of gravity's vector
TRUTH["tilt_offset"] = math.atan2(G * TRUTH["acc_scale"] * math.sin(TRUTH["mount"]) - TRUTH["acc_x_bias"],
                                  G * TRUTH["acc_scale"] * math.cos(TRUTH["mount"]) + TRUTH["acc_z_bias"])
POSES = (0.0, 90.0, -90.0)
SEEDS = range(20)


def _readings(pose, acc_noise, gyro_noise, rng):
    """Specific force at rest, (0, g) in the world (x forward, z up), in axes turned by pose + mount."""
    q = pose + TRUTH["mount"]
    forward = np.stack([np.cos(q), -np.sin(q)])   # the sensor's forward axis in the world, pitched down by q
    up = np.stack([np.sin(q), np.cos(q)])
    force = np.array([0.0, G])[:, None]
    ax = TRUTH["acc_scale"] * np.sum(forward * force, axis=0) + TRUTH["acc_x_bias"]
    az = TRUTH["acc_scale"] * np.sum(up * force, axis=0) + TRUTH["acc_z_bias"]
    n = pose.size
    return (ax + rng.normal(0, acc_noise, n), az + rng.normal(0, acc_noise, n),
            TRUTH["gyro_bias"] + rng.normal(0, gyro_noise, n))


def _log(seed, poses=POSES, seconds=5.0, acc_noise=0.03, gyro_noise=math.radians(0.2), tilt=False):
    rng = np.random.default_rng(seed)
    pose = np.repeat(np.radians(poses), round(seconds * RATE))
    ax, az, gyro = _readings(pose, acc_noise, gyro_noise, rng)
    n = pose.size
    columns = {"t_s": np.arange(n) / RATE, "pose_rad": pose, "acc_x_mps2": ax, "acc_z_mps2": az, "gyro_radps": gyro,
               "status": np.zeros(n, dtype=np.int64),
               "experiment": np.full(n, EXPERIMENT_ORDER.index("imu_rest"), dtype=np.int64)}
    if tilt:
        columns["tilt_rad"] = pose + 0.01 + rng.normal(0, math.radians(0.2), n)
    return Log(Path("imu.csv"), RATE, None, columns, np.arange(n, dtype=np.int64) + 4, 3)


def _coverage():
    estimates = [imu.estimate_imu(_log(seed)) for seed in SEEDS]
    return {name: sum(e.get(name).contains(truth) for e in estimates) for name, truth in TRUTH.items()}, estimates


def test_a_noise_free_log_gives_the_truth():
    e = imu.estimate_imu(_log(0, acc_noise=0.0, gyro_noise=0.0))
    for name, truth in TRUTH.items():
        assert e.get(name).value == pytest.approx(truth, rel=1e-9, abs=1e-12), name
    # the module's own reading equation is the rotation's
    ax, az = imu.accelerometer_reading(np.radians(POSES), TRUTH["mount"], TRUTH["acc_scale"], TRUTH["acc_x_bias"],
                                       TRUTH["acc_z_bias"])
    x, z, _ = _readings(np.radians(np.asarray(POSES)), 0.0, 0.0, np.random.default_rng(0))
    assert np.allclose(ax, x, atol=1e-12) and np.allclose(az, z, atol=1e-12)


def test_the_imu_intervals_hold_the_truth_in_18_of_20_seeds():
    hits, estimates = _coverage()
    assert all(n >= 18 for n in hits.values()), hits
    # the accuracy docs/identify.md reports
    worst = {name: max(abs(e.get(name).value - truth) for e in estimates) for name, truth in TRUTH.items()}
    assert worst["mount"] < math.radians(0.02) and worst["tilt_offset"] < math.radians(0.02), worst
    assert worst["gyro_bias"] < math.radians(0.005) and worst["acc_x_bias"] < 2e-3, worst


@pytest.mark.parametrize("broken", ["x bias dropped", "pose sign flipped"])
def test_an_imu_estimator_broken_on_purpose_misses_the_truth(monkeypatch, broken):
    right = imu.imu_regressors
    if broken == "x bias dropped":
        def wrong(pose, acc_x, acc_z, g=imu.G):
            X, y = right(pose, acc_x, acc_z, g)
            X = X.copy()
            X[: pose.size, 2] = 1e-9 * np.arange(pose.size)   # the x rows' bias column replaced by (almost) nothing
            return X, y
    else:
        def wrong(pose, acc_x, acc_z, g=imu.G):
            return right(-pose, acc_x, acc_z, g)
    monkeypatch.setattr(imu, "imu_regressors", wrong)
    hits, _ = _coverage()
    assert hits["mount"] < 18, hits


def test_the_tilt_column_gives_the_offset_the_law_sees():
    e = imu.estimate_imu(_log(1, tilt=True))
    assert e.tilt_offset.contains(0.01) and "tilt_rad" in e.how["tilt_offset"]


def test_one_pose_or_no_imu_column_is_one_line():
    with pytest.raises(IdentificationError, match=r"imu.csv: the IMU bench estimate: column pose_rad: one pose"):
        imu.estimate_imu(_log(0, poses=(0.0,)))
    log = _log(0)
    bare = Log(log.path, RATE, None, {k: v for k, v in log.columns.items() if k in ("t_s", "pose_rad", "status",
                                                                                 "experiment")}, log.lines, 3)
    with pytest.raises(LogError, match=r"imu.csv:3: column gyro_radps or acc_x_mps2 or tilt_rad: missing"):
        imu.estimate_imu(bare)
    short = log.select(np.arange(len(log)) < 500)
    with pytest.raises(LogError, match=r"needs at least 1 s"):
        imu.estimate_imu(short)
    no_pose = Log(log.path, RATE, None, {k: v for k, v in log.columns.items() if k != "pose_rad"}, log.lines, 3)
    with pytest.raises(LogError, match=r"column pose_rad: missing"):
        imu.estimate_imu(no_pose)

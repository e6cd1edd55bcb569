import numpy as np
import pytest

from drivers.errors import SafetyError
from drivers.kinematics import UR_DH, URKinematics, dh_table, dh_transform, pose_error
from drivers.ur_arm import pose_to_matrix

# Zero-configuration flange positions from UR's DH tables: (a2 + a3, -(d4 + d6), d1 - d5).
ZERO_POSE = {
    "ur3e": (-0.45675, -0.22315, 0.0665),
    "ur5e": (-0.8172, -0.2329, 0.0628),
    "ur10e": (-1.18425, -0.2907, 0.06085),
    "ur16e": (-0.8384, -0.2907, 0.06085),
}


@pytest.mark.parametrize("model", sorted(UR_DH))
def test_forward_kinematics_matches_published_zero_pose(model):
    T = URKinematics(model).fk(np.zeros(6))
    assert np.allclose(T[:3, 3], ZERO_POSE[model], atol=1e-6)


def test_forward_kinematics_equals_the_dh_product_and_includes_the_tcp():
    tcp = pose_to_matrix([0, 0, 0.12, 0, 0, 0])
    k = URKinematics("ur5e", tcp)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = np.eye(4)
        for qi, (d, a, alpha) in zip(q, dh_table("ur5e")):
            T = T @ dh_transform(qi, d, a, alpha)
        assert np.allclose(k.flange_pose(q), T, atol=1e-9)
        assert np.allclose(k.fk(q), T @ tcp, atol=1e-9)


@pytest.mark.parametrize("model", ["ur5e", "ur10e"])
def test_ik_round_trips_to_a_tenth_of_a_millimetre(model):
    k = URKinematics(model, pose_to_matrix([0, 0, 0.12, 0, 0, 0]))
    rng = np.random.default_rng(1)
    for _ in range(15):
        q = URKinematics.HOME_Q + rng.uniform(-0.6, 0.6, 6)
        T = k.fk(q)
        result = k.ik(T)
        dp, dr = pose_error(k.fk(result.q), T)
        assert dp < 1e-4 and dr < 0.01
        assert np.all(result.q >= k.lower - 1e-9) and np.all(result.q <= k.upper + 1e-9)


def test_unreachable_pose_is_reported():
    k = URKinematics("ur5e")
    far = pose_to_matrix([1.5, 0.0, 0.2, np.pi, 0, 0])
    assert not k.ik(far).reached()
    with pytest.raises(SafetyError, match="out of reach"):
        k.check_reachable({"press": far})


def test_reachability_of_a_pull_gives_a_joint_solution_per_pose():
    # Its speed is a benchmark figure (`robot-app bench kinematics`), not asserted here.
    k = URKinematics("ur10e", pose_to_matrix([0, 0, 0.12, 0, 0, 0]))
    poses = {n: pose_to_matrix([x, -0.6, z, np.pi, 0, 0]) for n, x, z in
             (("approach", 0.1, 0.08), ("press", 0.1, 0.0), ("slide end", 0.25, 0.0), ("lift", 0.25, 0.08))}
    solutions = k.check_reachable(poses)
    assert len(solutions) == 4
    for q, T in zip(solutions, poses.values()):
        assert pose_error(k.fk(q), T)[0] < 1e-4

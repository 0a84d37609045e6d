import numpy as np
from support import BS, STATE

from slam5g.backend.bound import landmark_information, landmark_std, vehicle_bound
from slam5g.model.channel import los_channel, surface_channel
from slam5g.model.likelihood import TABLE_I
from slam5g.model.measurements import Cluster, Measurements, Step, Truth
from slam5g.model.vehicle import trajectory, transition

Q = np.array([0.2, 0.2, 1e-3, 0.2])
PRIOR = np.array([0.3, 0.3, 0.03, 0.3])


def test_vehicle_bound_without_measurements_is_the_propagated_prior():
    traj = trajectory(STATE, 0.5, 6)
    std = vehicle_bound(traj, [], BS, TABLE_I, "all-paths", 0.9, [False] * 6, None, 0.5, Q, PRIOR)
    p = np.diag(PRIOR**2)
    for k in range(6):
        if k:
            _, f = transition(traj[k - 1], 0.5)
            p = f @ p @ f.T + np.diag(Q**2)
        np.testing.assert_allclose(std[k], np.sqrt(np.diag(p)), rtol=1e-10)


def test_vehicle_bound_with_the_los_at_step_one():
    traj = trajectory(STATE, 0.5, 1)
    std = vehicle_bound(traj, [], BS, TABLE_I, "specular", 0.9, [True], None, 0.5, Q, PRIOR)
    _, _, h = los_channel(STATE, BS)
    info = np.diag(1 / PRIOR**2) + 0.9 * h.T @ np.diag(1 / TABLE_I["BS"].std ** 2) @ h
    np.testing.assert_allclose(std[0], np.sqrt(np.diag(np.linalg.inv(info))), rtol=1e-10)
    assert std[0, 0] < 0.02  # the LOS pins the position to about a centimetre


def test_landmark_information_sums_the_detections():
    va = np.array([200.0, 0, 40])
    traj = trajectory(STATE, 0.5, 2)
    steps = []
    for k in (1, 2):
        z, _, _ = surface_channel(va, traj[k - 1], BS)
        steps.append(Step(k, (Cluster(z[None], "SM:0"), Cluster(np.zeros((1, 5)), "clutter"))))
    m = Measurements(0.5, BS, tuple(steps), Truth(traj, (("SM", va),)))
    info = landmark_information(m, TABLE_I, "all-paths")
    expected = np.zeros((3, 3))
    for k in (0, 1):
        _, h, _ = surface_channel(va, traj[k], BS)
        expected += h.T @ np.diag(1 / TABLE_I["SM"].std ** 2) @ h
    np.testing.assert_allclose(info[0], expected, rtol=1e-10)
    np.testing.assert_allclose(landmark_std(info)[0], np.sqrt(np.diag(np.linalg.inv(expected))))
    assert np.all(np.isinf(landmark_std(np.zeros((1, 3, 3)))))

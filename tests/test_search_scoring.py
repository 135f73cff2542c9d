"""Heuristics and the batched learned scoring (``mjxplan.search.scoring``)."""

import numpy as np
import pytest

from mjxplan import networks
from mjxplan import robot as robot_lib
from mjxplan.search import scoring


def test_heuristics_match_the_formulas():
    centers = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [3, 0, 0], [4, 0, 0]], float)
    succ, goal, d_max = np.array([[0, 1, 2, 3]]), np.array([1, 1, 2, 4]), 5.0
    d = np.array([1.0, 0.0, 0.0, 1.0])
    expected = 1 / (1 + np.exp(-5 * np.mean(1 - d / d_max)))
    np.testing.assert_allclose(scoring.h_goal(centers, succ, goal, d_max), [expected])
    np.testing.assert_allclose(scoring.h_safety(np.array([5.0])), [1 / (1 + np.exp(-1))])
    np.testing.assert_allclose(scoring.h_safety(np.array([5.0])),
                               np.asarray(networks.feasibility(np.float32(5.0))), rtol=1e-6)
    res = np.zeros((1, 4, 3))
    res[0, :, 0] = 0.01                                           # 4 cm of residual in total
    np.testing.assert_allclose(scoring.h_accuracy(res), [1 / (1 + np.exp(-(1 / 0.04) / 5))])


def test_buckets_hold_their_counts():
    assert [scoring.bucket(m) for m in (1, 16, 17, 700, 1024, 1500)] == [16, 16, 32, 1024, 1024,
                                                                           2048]


@pytest.mark.parametrize("gait", ["jump"])
def test_scorer_on_the_shipped_networks(gait):
    """A 10 cm step straight ahead of the standing pose scores as feasible (at the classifier's
    operating point) and above a 60 cm
    leap, and the predicted base lands above the new footholds at about the standing height."""
    robot = robot_lib.load()
    clf = networks.load_default(gait, "classifier")
    scorer = scoring.Scorer(robot, clf, networks.load_default(gait, "predictor"))
    feet = np.asarray(robot.nominal_feet, np.float32).copy()
    feet[:, 2] = 0.0
    pos = np.array([0.0, 0.0, 0.27], np.float32)
    q = np.tile(np.asarray(robot_lib.HOME_LEG_ANGLES, np.float32), 4)
    state = np.concatenate([[1, 0, 0, 0], q, np.zeros(6)]).astype(np.float32)
    step = feet + np.array([0.10, 0.0, 0.0], np.float32)
    leap = feet + np.array([0.60, 0.0, 0.0], np.float32)
    out = scorer(state, pos, 0.0, feet, np.stack([step, leap]))
    assert out["logits"].shape == (2,) and out["next_state"].shape == (2, 22)
    p = scoring.h_safety(out["logits"])
    assert p[0] >= clf.config.threshold and p[0] > p[1], p      # its own operating point
    np.testing.assert_allclose(out["next_pos"][0, :2], [0.10, 0.0], atol=0.05)
    assert 0.18 < out["next_pos"][0, 2] < 0.36

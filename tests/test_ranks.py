"""maroesl_jax.ranks on hand-worked cases."""

import math

import numpy as np
import pytest

from maroesl_jax.ranks import rank_agreement, rankdata, spearman_rho


def test_rankdata_averages_ties():
    np.testing.assert_array_equal(rankdata([10.0, 30.0, 20.0, 20.0]), [1.0, 4.0, 2.5, 2.5])


def test_spearman_rho_of_hand_worked_lists():
    assert spearman_rho([1, 2, 3], [10, 20, 30]) == pytest.approx(1.0)
    assert spearman_rho([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert spearman_rho([3, 1, 2], [2.5, 0.0, 3.0]) == pytest.approx(0.5)  # ranks (3,1,2) vs (2,1,3)
    assert math.isnan(spearman_rho([1, 1, 1], [1, 2, 3]))
    with pytest.raises(ValueError, match="equal length"):
        spearman_rho([1], [1])


def test_rank_agreement_top1_and_regret():
    out = rank_agreement(["a", "b", "c"], offline=[3, 1, 2], online=[2.5, 0.0, 3.0])
    assert out["offline_top1"] == "a" and out["online_top1"] == ["c"] and not out["top1_agrees"]
    assert out["regret"] == pytest.approx(0.5) and out["spearman_rho"] == pytest.approx(0.5)
    assert out["offline_order"] == ["a", "c", "b"] and out["online_order"] == ["c", "a", "b"]
    tie = rank_agreement(["a", "b"], offline=[1, 0], online=[2, 2])
    assert tie["top1_agrees"] and tie["regret"] == 0.0

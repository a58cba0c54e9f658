"""Which candidates are rendered: the selection rules (`ugna.synthesis.selection`), the
renderer confidence they use (`ugna.render.footprint_coverage`, `pose_confidence`), and the
ue-confidence rule inside the ugna paradigm, all against answers worked out by hand."""
import numpy as np
import pytest

from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.render import footprint_coverage
from ugna.synthesis.selection import (CONFIDENCE_FLOOR, confidence_weighted, pose_confidence,
                                      select_candidates)

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


def camera(eye=(0.0, 0.0, 0.0), target=(0.0, 10.0, 0.0), w=16, h=12, f=8.0) -> Camera:
    return Camera(look_at(np.asarray(eye, float), np.asarray(target, float)),
                  intrinsics_matrix(f, f, (w - 1) / 2, (h - 1) / 2), w, h)


# -- the rules ----------------------------------------------------------------------------------
def test_planted_confidences_reorder_the_uncertainty_ranking_as_the_rule_says():
    u = np.array([1.0, 0.9, 0.5, 0.0, 0.7])
    c = np.array([0.1, 1.0, 1.0, 1.0, 0.0])
    rng = np.random.default_rng(0)
    # by hand: u' = u (min 0, max 1); score = u' x (c + 0.01): 0.11, 0.909, 0.505, 0, 0.007
    score = confidence_weighted(u, c, 1.0)
    assert np.allclose(score, u * (c + CONFIDENCE_FLOOR))
    assert select_candidates("ue-confidence", u, c, 3, rng, 5).tolist() == [1, 2, 0]
    assert select_candidates("ue", u, c, 3, rng, 5).tolist() == [0, 1, 4]
    assert select_candidates("confidence", u, c, 3, rng, 5).tolist() == [1, 2, 3]  # ties: first
    # weight 0 is the UE's order; a large weight is the confidence's among the uncertain ones
    assert select_candidates("ue-confidence", u, c, 3, rng, 5, weight=0.0).tolist() == [0, 1, 4]
    assert select_candidates("ue-confidence", u, c, 2, rng, 5, weight=8.0).tolist() == [1, 2]


@pytest.mark.parametrize("constant", [0.0, 0.3, 1.0])
def test_ue_confidence_with_a_constant_confidence_is_the_ue(constant):
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.normal(size=20)
        u[rng.integers(0, 20, 3)] = u[0]  # ties too
        c = np.full(20, constant)
        for w in (0.5, 1.0, 3.0):
            assert (select_candidates("ue-confidence", u, c, 3, rng, 20, w).tolist()
                    == select_candidates("ue", u, c, 3, rng, 20).tolist())


def test_the_ue_confidence_score_does_not_depend_on_the_ues_units():
    u = np.array([0.2, 3.0, -1.0, 0.5])
    c = np.array([0.5, 0.2, 0.9, 1.0])
    assert np.allclose(confidence_weighted(u, c, 1.0), confidence_weighted(7.0 * u - 3.0, c, 1.0))


# -- the confidences ----------------------------------------------------------------------------
def test_pose_confidence_is_one_at_a_training_pose_and_falls_with_distance_and_turn():
    train = [camera(eye=(x, 0.0, 0.0), target=(x, 10.0, 0.0)) for x in (0.0, 2.0, 4.0)]
    turned = camera(eye=(2.0, 0.0, 0.0),
                    target=(2.0 + 10 * np.sin(np.radians(30)), 10 * np.cos(np.radians(30)), 0))
    moved = camera(eye=(2.0, 2.0, 0.0), target=(2.0, 12.0, 0.0))  # one spacing (2) forward
    got = pose_confidence([train[1], turned, moved], train)
    assert np.allclose(got, [1.0, np.exp(-0.5), np.exp(-0.5)], atol=1e-9)


def test_footprint_coverage_counts_the_cells_the_geometry_reaches():
    cam = camera()  # at the origin looking along +y; 16 x 12 pixels, f = 8
    xs, zs = np.meshgrid(np.linspace(-30, 30, 200), np.linspace(-30, 30, 200))
    wall = np.stack([xs.ravel(), np.full(xs.size, 10.0), zs.ravel()], 1)  # fills the view
    assert footprint_coverage([cam], wall, grid=(3, 4)).tolist() == [1.0]
    right = wall[wall[:, 0] > 1.0]  # half the image (the centre column of cells excluded)
    assert footprint_coverage([cam], right, grid=(3, 4)).tolist() == [0.5]
    behind = wall * np.array([1.0, -1.0, 1.0])
    assert footprint_coverage([cam], behind, grid=(3, 4)).tolist() == [0.0]
    faint = footprint_coverage([cam], wall, np.full(len(wall), 1e-6), grid=(3, 4))
    assert faint.tolist() == [0.0]  # too little opacity in any cell

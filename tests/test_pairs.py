"""Two matched objects whose edge fits several landmark pairs: the rangefinder's height, the
prior and the descriptors decide which pair they are, in that order; nothing deciding is a
refusal, not a guess."""

from __future__ import annotations

import numpy as np

from semantic.frontend.pairs import PairEvidence, PairReading, decide_pair
from semantic.frontend.pose import PoseFailure, PoseHypothesis
from semantic.geometry import make_pose

COV = np.diag([1e-4] * 3 + [0.02**2] * 3)  # 0.6 deg, 2 cm


def reading(position, similarity=(0.3, 0.3), k: int = 0) -> PairReading:
    pose = PoseHypothesis(
        make_pose(np.eye(3), np.array(position, float)), np.ones(2, bool), 0.01, COV
    )
    return PairReading(np.array([2 * k, 2 * k + 1]), np.array(similarity), pose)


def test_one_posed_reading_is_taken_as_it_is():
    failed = PairReading(np.array([2, 3]), np.array([0.5, 0.5]), PoseFailure("disagree"))
    only = reading([1.0, 2.0, 1.5])
    assert decide_pair([failed, only], PairEvidence()) == (only, "")
    assert isinstance(decide_pair([failed], PairEvidence()), PoseFailure)


def test_the_rangefinder_height_decides_between_two_floors():
    low, high = reading([1.0, 2.0, 1.0], k=0), reading([1.0, 2.0, 2.0], k=1)
    chosen, why = decide_pair([low, high], PairEvidence(height=2.02))
    assert chosen is high and why == "the rangefinder's height"


def test_a_height_every_reading_contradicts_is_left_out_and_the_prior_decides():
    """The beam on an object below reads 0.7 m: neither reading has that height."""
    a, b = reading([1.0, 2.0, 1.5], k=0), reading([6.0, 2.0, 1.5], k=1)
    prior = make_pose(np.eye(3), np.array([5.9, 2.1, 1.5]))
    chosen, why = decide_pair(
        [a, b],
        PairEvidence(height=0.7, prior=prior, prior_covariance=np.diag([1e-3] * 3 + [0.01] * 3)),
    )
    assert chosen is b and why == "the prior"
    # Without its covariance, a recent fix gates by position within the tracking radius.
    chosen, why = decide_pair([a, b], PairEvidence(prior=prior, prior_radius=0.6))
    assert chosen is b and why == "the prior"


def test_descriptors_decide_a_symmetric_layout_without_a_prior():
    a = reading([1.0, 2.0, 1.5], (0.4, 0.5), k=0)
    b = reading([6.0, 2.0, 1.5], (0.05, 0.5), k=1)
    chosen, why = decide_pair([a, b], PairEvidence(height=1.5))
    assert chosen is a and why == "descriptors"


def test_nothing_telling_two_readings_apart_is_a_refusal():
    a = reading([1.0, 2.0, 1.5], (0.3, 0.4), k=0)
    b = reading([6.0, 2.0, 1.5], (0.35, 0.3), k=1)
    far = make_pose(np.eye(3), np.array([20.0, 0.0, 1.5]))  # agrees with neither: not used
    decided = decide_pair([a, b], PairEvidence(height=1.5, prior=far, prior_radius=0.6))
    assert isinstance(decided, PoseFailure) and "ambiguous" in decided.reason


def _pair_scene(box_b: list[float]):
    """A map of a chair and a desk 3 m apart, seen 3 m ahead by a level camera (gravity
    along its +y), the desk's box at ``box_b``; the localizer and the matcher's candidates."""
    from semantic.frontend.config import FrontendConfig
    from semantic.frontend.graph import ObjectGraph
    from semantic.frontend.localizer import SemanticLocalizer
    from semantic.frontend.match import Candidates
    from semantic.mapping.semantic_map import SemanticMap
    from semantic.types import Calibration, CameraIntrinsics

    camera = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    T = make_pose(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), np.array([0.0, 0.0, 1.2]))
    world = np.array([[-1.5, 3.0, 0.6], [1.5, 3.0, 0.5]])
    smap = SemanticMap(
        classes=np.array(["chair", "desk"]),
        positions=world,
        covariances=np.repeat(np.eye(3)[None] * 0.03**2, 2, axis=0),
        observations=np.array([20, 20]),
        descriptors=np.zeros((0, 128), np.uint8),
        descriptor_offsets=np.zeros(3, dtype=int),
        keyframe_poses=np.zeros((0, 4, 4)),
        cloud_points=np.zeros((0, 3), np.float32),
        cloud_offsets=np.zeros(1, dtype=int),
    )
    cfg = FrontendConfig(use_icp=False)
    localizer = SemanticLocalizer(smap, Calibration(camera=camera), cfg)
    camera_points = (world - T[:3, 3]) @ T[:3, :3]
    graph = ObjectGraph(
        timestamp=0.0,
        classes=np.array(["chair", "desk"]),
        scores=np.array([0.9, 0.9]),
        positions=camera_points,
        covariances=np.repeat(np.eye(3)[None] * 0.02**2, 2, axis=0),
        descriptors=[np.zeros((0, 128), np.uint8)] * 2,
        boxes=np.array([[100.0, 150.0, 260.0, 330.0], box_b]),
        gravity=np.array([0.0, 1.0, 0.0]),
        height=1.2,
    )
    cands = Candidates(np.array([0, 1]), np.array([0, 1]), np.zeros(2))
    return localizer, graph, cands, T


def test_a_pair_with_a_box_cut_by_the_image_edge_gives_no_pose():
    """Two objects are no redundancy: a box cut by the image edge centres on its visible part
    only, decimetres off in a way nothing else catches, so such a pair is refused."""
    localizer, graph, cands, T = _pair_scene([420.0, 160.0, 580.0, 320.0])
    whole, chosen = localizer._pair_pose(graph, cands, np.array([0, 1]), PairEvidence())
    assert isinstance(whole, PoseHypothesis) and list(chosen) == [0, 1]
    np.testing.assert_allclose(whole.T[:3, 3], T[:3, 3], atol=0.01)
    localizer, graph, cands, _ = _pair_scene([480.0, 160.0, 640.0, 320.0])  # at the right edge
    cut, _ = localizer._pair_pose(graph, cands, np.array([0, 1]), PairEvidence())
    assert isinstance(cut, PoseFailure) and "cut by the image edge" in cut.reason

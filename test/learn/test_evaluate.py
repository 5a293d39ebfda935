"""End-to-end tests of the evaluation protocol on small sequences built here."""

import dataclasses
import json
import math
import shutil

import cv2
import numpy as np
import pytest

from loopgnn_ros.core.features import create_extractor
from loopgnn_ros.core.geometry import BODY_T_OPTICAL, make_pose
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.loop_rule import LoopRule
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.types import CameraIntrinsics, Keyframe
from loopgnn_ros.core.vlad import VladVocabulary
from loopgnn_ros.data.sequence import KeyframeSequence
from loopgnn_ros.learn.evaluate import (
    CLOSURE_KEYS,
    METRIC_KEYS,
    EvaluationResult,
    evaluate,
    evaluate_sequence,
    sequence_labels,
)
from loopgnn_ros.learn.methods import METHOD_NAMES, EvalSettings, PairScores, SequenceData, create_method
from loopgnn_ros.learn.methods.gnn import GnnRansacMethod, select_for_verification

SIZE = 160


def _texture(rng: np.random.Generator, width: int) -> np.ndarray:
    img = np.full((SIZE, width, 3), 90, np.uint8)
    for _ in range(width // 3):
        x, y = int(rng.integers(0, width)), int(rng.integers(0, SIZE))
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(3, 12)), colour, -1)
        else:
            cv2.rectangle(
                img, (x, y), (x + int(rng.integers(4, 20)), y + int(rng.integers(4, 20))), colour, -1
            )
    return img


def make_loop_sequence(
    n_lap: int = 24, laps: int = 2, seed: int = 0, alias: bool = False
) -> KeyframeSequence:
    """Return a circuit driven ``laps`` times (lap 2 revisits lap 1 0.3 m aside), images from one strip."""
    rng = np.random.default_rng(seed)
    step = 24
    strip = _texture(rng, step * n_lap + SIZE)
    if alias:  # the place half a lap on looks exactly like the start (facing the other way): an alias
        width = 5 * step + SIZE
        strip[:, n_lap // 2 * step : n_lap // 2 * step + width] = strip[:, :width]
    radius = n_lap * 0.5 / (2 * math.pi)
    keyframes, images, gt = [], [], []
    for i in range(n_lap * laps):
        j, lap = i % n_lap, i // n_lap
        theta = 2 * math.pi * j / n_lap
        r = radius + 0.3 * lap
        yaw = theta + math.pi / 2
        rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        pose = make_pose([r * math.cos(theta), r * math.sin(theta), 0.0], rot)
        x0 = j * step + 2 * lap
        img = strip[:, x0 : x0 + SIZE].astype(np.int16) + rng.integers(-8, 9, (SIZE, SIZE, 3))
        images.append(np.clip(img, 0, 255).astype(np.uint8))
        keyframes.append(Keyframe(i, 1_000_000_000 * (i + 1), pose))
        gt.append(pose)
    return KeyframeSequence.from_images(
        name=f"loop{seed}" + ("_alias" if alias else ""),
        intrinsics=CameraIntrinsics(150.0, 150.0, SIZE / 2, SIZE / 2, SIZE, SIZE),
        body_t_camera=BODY_T_OPTICAL,
        keyframes=keyframes,
        images=images,
        gt_poses=np.stack(gt),
    )


def _settings(protocol: str = "online", **kw) -> EvalSettings:
    kw.setdefault("vocabulary", VOCABULARY.get("path"))
    kw.setdefault("extractor", "orb")
    return EvalSettings(
        protocol=protocol,
        retrieval=RetrievalConfig(retrieval_ratio=0.1, min_neighbours=3, max_neighbours=10, exclude_recent=4),
        max_keypoints=300,
        progress=False,
        **kw,
    )


VOCABULARY: dict = {}


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    seq = make_loop_sequence()
    orb = create_extractor("orb", max_keypoints=300)
    feats = [orb.extract(seq.image(i)) for i in range(len(seq))]
    vocab = VladVocabulary.fit(
        [f.descriptors for f in feats],
        n_clusters=8,
        metric="euclidean",
        extractor="orb",
        max_descriptors=4000,
    )
    path = tmp_path_factory.mktemp("vocab") / "vlad_orb.npz"
    vocab.save(path)
    VOCABULARY["path"] = path
    return seq


def _check_metrics(row):
    assert set(row) == set(METRIC_KEYS)
    for key in ("ap", "mr", "ap_all", "mr_all"):
        assert row[key] is None or 0.0 <= row[key] <= 1.0
    assert row["pairs_scored"] >= row["pairs_verified"] >= 0
    assert row["seconds"] >= 0


def _check_operating_point(run):
    """The node's operating point of a verifying row agrees with its accept mask and labels."""
    m = run.metrics
    accepted = run.pairs.accepted
    assert accepted is not None and accepted.shape == run.labels.shape
    assert not (accepted & ~run.pairs.verified).any()  # nothing is accepted without verification
    true = int((accepted & run.labels).sum())
    assert m["closures"] == int(accepted.sum())
    assert m["closures_true"] == true
    assert m["closures_true"] + m["closures_false"] == m["closures"]
    if m["closures"]:
        assert m["closure_precision"] == pytest.approx(true / m["closures"])
    else:
        assert m["closure_precision"] is None
    assert m["closure_recall"] == pytest.approx(true / int(run.labels.sum()))
    assert m["closure_recall_all"] == pytest.approx(true / run.n_positives)
    assert m["closure_recall_all"] <= m["closure_recall"]


@pytest.mark.parametrize("protocol", ["online", "paper"])
def test_baselines_end_to_end(sequence, protocol, tmp_path, monkeypatch):
    from loopgnn_ros.core.detector import LoopDetector

    published = []  # closures the LoopDetector published (online: every detector row goes through it)
    process = LoopDetector.process_features

    def spy(self, keyframe, features):
        out = process(self, keyframe, features)
        published.extend((c.query_id, c.match_id) for c in out.closures)
        return out

    monkeypatch.setattr(LoopDetector, "process_features", spy)
    methods = [create_method(n) for n in ("vlad", "bow", "xfeat-ransac")]
    result = evaluate([sequence], methods, _settings(protocol, cache_dir=tmp_path))
    data = result.to_json()
    row = data["sequences"]["loop0"]
    assert set(row) == {"vlad", "bow", "xfeat-ransac"}
    for name in row:
        _check_metrics(row[name])
        assert row[name]["pairs_scored"] > 0
        assert row[name]["ap_all"] <= row[name]["ap"] + 1e-12
    assert row["vlad"]["pairs_verified"] == 0 and row["vlad"]["rpe_deg"] is None
    ransac = row["xfeat-ransac"]
    assert ransac["pairs_verified"] == ransac["pairs_scored"] == row["vlad"]["pairs_scored"]
    # the revisits are near-identical images: verification finds them, and VLAD ranks them well
    assert ransac["ap"] > 0.5 and row["vlad"]["ap"] > 0.3
    assert ransac["rpe_deg"] is not None and 0.0 <= ransac["rpe_deg"] <= 180.0
    assert 0.0 <= ransac["ate"] <= 2.0
    assert data["mean"]["vlad"] == row["vlad"]
    json.dumps(data, allow_nan=False)
    # features were cached on disk and reused
    assert list(tmp_path.rglob("features_orb_300_*.npz"))
    # the node's operating point: the xfeat-ransac row's closures, none for the unverified rows
    run = result.sequences[0].runs["xfeat-ransac"]
    _check_operating_point(run)
    assert ransac["closures"] > 5 and ransac["closures_true"] > 0
    for name in ("vlad", "bow"):
        assert all(row[name][k] is None for k in CLOSURE_KEYS)
    accepted = run.pairs.accepted
    assert accepted is not None
    assert set(np.flatnonzero(accepted).tolist()) <= set(run.pairs.poses)  # published: RANSAC accepted ...
    # ... and, the scorer scoring every pair 1, a fused verified score (1 - w) ratio + w >= the threshold
    rule = EvalSettings().rule
    w = rule.gnn_weight
    least_ratio = (rule.min_verified_score - w) / (1 - w)
    assert np.all(run.pairs.score[accepted] >= least_ratio - 1e-9)
    if protocol == "online":  # exactly the closures the detector published
        assert sorted(published) == sorted(k for k, a in zip(run.pairs.keys(), accepted, strict=True) if a)
        assert ransac["closures"] == len(published) < int(np.count_nonzero(run.pairs.score > 0))
    else:  # every accepted pair at least that strong, no per-keyframe cap
        strong = run.pairs.score >= least_ratio - 1e-9
        np.testing.assert_array_equal(accepted, strong & (run.pairs.score > 0))


def test_threaded_xfeat_ransac_row_is_identical(sequence):
    rows = []
    for threads in (1, 2):
        run = evaluate([sequence], [create_method("xfeat-ransac")], _settings(verification_threads=threads))
        pairs = run.sequences[0].runs["xfeat-ransac"].pairs
        rows.append((pairs.keys(), pairs.score.tolist(), pairs.verified.tolist()))
    assert rows[0] == rows[1]
    assert sum(s > 0 for s in rows[0][1]) > 5  # accepted pairs exist, so the comparison means something
    with pytest.raises(ValueError, match="verification_threads"):
        _settings(verification_threads=0)


def test_online_retrieval_is_causal_and_paper_sees_all(sequence):
    n = len(sequence)
    rng = np.random.default_rng(0)
    sim = rng.random((n, n)).astype(np.float32)
    sim = (sim + sim.T) / 2
    online = SequenceData(sequence, _settings("online"), np.zeros((n, n), bool)).neighbourhoods(sim)
    paper = SequenceData(sequence, _settings("paper"), np.zeros((n, n), bool)).neighbourhoods(sim)
    for q in range(n):
        assert np.all(online[q] < q - 4)
        assert np.all(np.abs(paper[q] - q) > 4)
        # K = clip(round(0.1 * map size), 3, 10), limited by the eligible keyframes
        assert len(paper[q]) == 5
        assert len(online[q]) == min(max(round(0.1 * q), 3), 10, max(q - 4, 0))
        if len(paper[q]):
            # best first by similarity
            assert np.all(np.diff(sim[q, paper[q]]) <= 0)
    assert len(online[0]) == 0 and np.any(paper[0] > 0)
    # end to end: pairs outside the recent window only, query > match
    pairs = evaluate_sequence(sequence, [create_method("vlad")], _settings("online")).runs["vlad"].pairs
    assert np.all(pairs.query - pairs.match > 4)


def test_missing_checkpoint_skips_only_that_method(sequence, tmp_path):
    settings = _settings(checkpoints=(("loopgnn", tmp_path / "nope.pt"),))
    result = evaluate_sequence(sequence, [create_method("loopgnn"), create_method("vlad")], settings)
    assert "vlad" in result.runs
    assert "loopgnn" in result.skipped and "nope.pt" in result.skipped["loopgnn"]
    assert EvaluationResult([result]).to_json()["skipped"]["loop0"]["loopgnn"]


def test_operating_point_known_answer():
    from types import SimpleNamespace

    from loopgnn_ros.learn.evaluate import mean_metrics, pair_metrics

    # 6 scored pairs, the first 4 loops; the node accepts pairs 0, 1 (loops) and 4 (not a loop)
    query = np.array([10, 11, 12, 13, 14, 15])
    match = np.array([0, 1, 2, 3, 4, 5])
    labels = np.zeros((16, 16), bool)
    labels[query[:4], match[:4]] = labels[match[:4], query[:4]] = True
    positives = {(9, 0)}  # one more loop outside the recent window that no pair scored
    data = SimpleNamespace(
        labels=labels,
        positive_pairs=lambda: set(positives),
        sequence=SimpleNamespace(gt_poses=None, body_t_camera=None),
    )
    accepted = np.array([True, True, False, False, True, False])
    pairs = PairScores(
        query, match, np.linspace(1.0, 0.5, 6), np.ones(6, bool), accepted=accepted, seconds=0.5
    )
    row = pair_metrics(data, pairs, verifies=True).metrics
    assert set(row) == set(METRIC_KEYS)
    assert (row["closures"], row["closures_true"], row["closures_false"]) == (3, 2, 1)
    assert row["closure_precision"] == pytest.approx(2 / 3)
    assert row["closure_recall"] == pytest.approx(1 / 2)  # 2 of the 4 scored loops
    assert row["closure_recall_all"] == pytest.approx(2 / 5)  # 2 of the 5 loops (ap_all's positives)
    # no closure: no precision, recall 0; rows that do not verify (or carry no mask) report none
    none = PairScores(query, match, pairs.score, np.ones(6, bool), accepted=np.zeros(6, bool))
    empty = pair_metrics(data, none, verifies=True).metrics
    assert (empty["closures"], empty["closure_precision"], empty["closure_recall"]) == (0, None, 0.0)
    no_mask = PairScores(query, match, pairs.score, np.ones(6, bool))
    for run in (pair_metrics(data, pairs, verifies=False), pair_metrics(data, no_mask, verifies=True)):
        assert all(run.metrics[k] is None for k in CLOSURE_KEYS)
    # the mean over sequences skips a sequence without a value (no closure: no precision)
    mean = mean_metrics([row, empty])
    assert mean["closures"] == pytest.approx(1.5) and mean["closure_precision"] == pytest.approx(2 / 3)
    assert mean["closure_recall"] == pytest.approx(1 / 4)


def test_pair_scores_accept_mask_from_records():
    records = [(5, 1, 0.2), (3, 0, 1.0), (1, 5, 0.4)]
    assert PairScores.from_records(records).accepted is None
    pairs = PairScores.from_records(records, accepted={(5, 1): True})
    assert pairs.keys() == [(3, 0), (5, 1)]
    np.testing.assert_array_equal(pairs.accepted, [False, True])


def test_pair_scores_average_over_cliques():
    pairs = PairScores.from_records([(1, 5, 0.2), (5, 1, 0.6), (3, 0, 1.0), (2, 2, 0.5)])
    assert pairs.keys() == [(3, 0), (5, 1)]
    np.testing.assert_allclose(pairs.score, [1.0, 0.4])


def test_select_for_verification():
    scores = np.array([0.1, 0.95, 0.5, 0.92, 0.3, 0.2, 0.4, 0.6, 0.7, 0.0])
    np.testing.assert_array_equal(select_for_verification(scores, 0.1, 0.99), [1])
    np.testing.assert_array_equal(select_for_verification(scores, 0.1, 0.9), [1, 3])
    np.testing.assert_array_equal(select_for_verification(scores, 0.3, 0.99), [1, 3, 8])


def test_registry_knows_table_rows():
    assert {
        "vlad",
        "bow",
        "calc",
        "loopcnn",
        "xfeat-ransac",
        "loopgnn",
        "pair-netvlad",
        "loopgnn-ransac",
    } <= set(METHOD_NAMES)
    with pytest.raises(ValueError, match="unknown method"):
        create_method("dbow3")


def test_eligibility_and_positives(sequence):
    labels = np.zeros((len(sequence), len(sequence)), bool)
    labels[30, 2] = labels[2, 30] = labels[6, 3] = labels[3, 6] = True
    data = SequenceData(sequence, _settings(), labels)
    assert data.positive_pairs() == {(30, 2)}  # (6, 3) lies in the recent window


@pytest.fixture(scope="module")
def feature_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("features")


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    torch = pytest.importorskip("torch")
    from loopgnn_ros.core.model.checkpoint import save_checkpoint
    from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig

    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("ckpt")
    paths = {}
    for name, depth in (("loopgnn", 1), ("pair-netvlad", 0)):
        config = ModelConfig(descriptor_dim=64, n_clusters=8, node_dim=32, edge_dim=8, depth=depth, heads=2)
        paths[name] = folder / f"{name}.pt"
        save_checkpoint(paths[name], LoopGNN(config).eval(), extractor="xfeat")
    return tuple(paths.items())


def _expected_verification(
    protocol: str, rule: LoopRule, gnn: PairScores, vlad: PairScores, ransac: PairScores
) -> tuple[np.ndarray, np.ndarray]:
    """Re-derive which pairs loopgnn-ransac verifies: (picked by score, picked or following a loop).

    paper: the top 5 % of all GNN scores (plus any above 0.9); online: the node's loop rule keyframe by
    keyframe (score >= threshold, best first, at most ``max_verifications`` including followed loops).
    """
    strong: list[tuple[int, int]] = []  # loops accepted with an inlier ratio >= 0.5, in keyframe order

    def follows(q: int, m: int) -> bool:
        return any(q - 3 <= q2 < q and abs(m - m2) <= 2 for q2, m2 in strong)

    picked = np.zeros(len(gnn), dtype=bool)
    expected = np.zeros(len(gnn), dtype=bool)
    top = np.zeros(len(gnn), dtype=bool)
    top[select_for_verification(gnn.score, 0.05, 0.9)] = True
    for q in np.unique(gnn.query):
        idx = np.flatnonzero(gnn.query == q)
        if protocol == "paper":
            chosen = [k for k in range(idx.size) if top[idx[k]] or follows(int(q), int(gnn.match[idx[k]]))]
            picked[idx[top[idx]]] = True
        else:
            scores = gnn.score[idx].astype(np.float32)
            _, chosen = rule.select(scores, vlad.score[idx].astype(np.float32), lambda k: False)
            picked[idx[chosen]] = True
            matches = gnn.match[idx]
            _, chosen = rule.select(
                scores,
                vlad.score[idx].astype(np.float32),
                lambda k, q=q, m=matches: follows(int(q), int(m[k])),
            )
        expected[idx[chosen]] = True
        strong += [(int(q), int(gnn.match[i])) for i in idx[chosen] if ransac.score[i] >= 1.5]
    return picked, expected


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["online", "paper"])
def test_gnn_rows_through_the_scorer_interface(sequence, checkpoints, feature_cache, protocol):
    import torch

    torch.set_num_threads(1)
    settings = _settings(
        protocol,
        extractor="xfeat",
        vocabulary=None,
        checkpoints=checkpoints,
        ransac_fraction=0.05,
        ransac_budget=0.0,  # the paper pick unbounded here; its budgets: test_paper_pick.py
        ransac_running_budget=0.0,
        sequence=SequenceGuideConfig(depth=3, width=2, min_inlier_ratio=0.5, rank_width=0),
        cache_dir=feature_cache,
    )
    # an untrained GNN's scores sit in a narrow band: the node's rule verifies its top fifth, 3 a keyframe
    untrained = evaluate_sequence(sequence, [create_method("loopgnn")], settings).runs["loopgnn"].pairs
    threshold = float(np.quantile(untrained.score, 0.8))
    rule = LoopRule(
        score_threshold=threshold, max_verifications=3, verified_score="inlier-ratio", min_verified_score=0.0
    )
    settings = dataclasses.replace(settings, rule=rule)
    names = ("pair-netvlad", "loopgnn", "loopgnn-ransac", "vlad")
    result = evaluate_sequence(sequence, [create_method(n) for n in names], settings, keep_data=True)
    assert not result.skipped
    rows = {n: r.metrics for n, r in result.runs.items()}
    for row in rows.values():
        _check_metrics(row)
    # the GNN rows score the same VLAD neighbourhoods as the vlad row
    assert result.runs["loopgnn"].pairs.keys() == result.runs["vlad"].pairs.keys()
    assert rows["loopgnn"]["pairs_verified"] == 0
    n = rows["loopgnn"]["pairs_scored"]
    assert 0 < rows["loopgnn-ransac"]["pairs_verified"] < n
    ransac = result.runs["loopgnn-ransac"].pairs
    gnn = result.runs["loopgnn"].pairs
    assert ransac.keys() == gnn.keys()
    # verified = what the protocol picks plus exactly the pairs continuing a loop accepted (inlier ratio
    # >= 0.5, i.e. scored >= 1.5) for one of the 3 keyframes before, with a match at most 2 from its match
    picked, expected = _expected_verification(protocol, settings.rule, gnn, result.runs["vlad"].pairs, ransac)
    np.testing.assert_array_equal(ransac.verified, expected)
    assert (expected & ~picked).any(), "no pair was verified by following a loop"
    # loopgnn-ransac's closures: accepted verified pairs (scored 1 + inlier ratio), none for the GNN rows
    _check_operating_point(result.runs["loopgnn-ransac"])
    assert rows["loopgnn-ransac"]["closures"] > 0
    assert np.all(ransac.score[ransac.accepted] >= 1.0)
    assert all(rows["loopgnn"][k] is None for k in CLOSURE_KEYS) and gnn.accepted is None
    # the pick alone, without following loops
    plain = GnnRansacMethod(guided=False).run(result.data)
    np.testing.assert_array_equal(plain.verified, picked)
    # RANSAC as a gate only: the same pairs verified and accepted, the accepted ones ranked by their GNN score
    result.data.settings = dataclasses.replace(
        settings, rule=dataclasses.replace(settings.rule, verified_score="clique")
    )
    gated = GnnRansacMethod().run(result.data)
    np.testing.assert_array_equal(gated.verified, ransac.verified)
    assert gated.accepted is not None and ransac.accepted is not None
    np.testing.assert_array_equal(gated.accepted, ransac.accepted)
    np.testing.assert_allclose(gated.score[gated.accepted], 1.0 + np.clip(gnn.score[gated.accepted], 0, 1))
    np.testing.assert_array_equal(gated.score[~gated.verified], gnn.score[~gated.verified])
    assert np.all(gated.score[gated.verified & ~gated.accepted] == 0.0)
    # the node's accept threshold publishes only the accepted pairs whose verified score reaches it
    cut = float(np.median(gated.score[gated.accepted]) - 1.0)
    result.data.settings = dataclasses.replace(
        settings, rule=dataclasses.replace(settings.rule, verified_score="clique", min_verified_score=cut)
    )
    strict = GnnRansacMethod().run(result.data)
    assert strict.accepted is not None
    np.testing.assert_array_equal(strict.verified, gated.verified)
    np.testing.assert_array_equal(strict.accepted, gated.accepted & (gated.score - 1.0 >= cut))
    assert 0 < strict.accepted.sum() < gated.accepted.sum()
    _check_neighbour_ranks(result.data, settings, ransac)
    # verifying on two threads (loopgnn-ransac always, xfeat-ransac in both protocols) changes nothing
    single = evaluate_sequence(sequence, [create_method("xfeat-ransac")], settings).runs["xfeat-ransac"].pairs
    threaded_settings = dataclasses.replace(settings, verification_threads=2)
    names = ("loopgnn-ransac", "xfeat-ransac")
    threaded = evaluate_sequence(sequence, [create_method(n) for n in names], threaded_settings).runs
    for got, want in ((threaded["loopgnn-ransac"].pairs, ransac), (threaded["xfeat-ransac"].pairs, single)):
        assert got.keys() == want.keys()
        np.testing.assert_array_equal(got.score, want.score)
        np.testing.assert_array_equal(got.verified, want.verified)


def _check_neighbour_ranks(data, settings, plain):
    """Unverified pairs next to a strong loop of their query rank just below it; nothing else changes."""
    width, step = 3, 0.05
    sequence = dataclasses.replace(settings.sequence, rank_width=width, rank_step=step)
    data.settings = dataclasses.replace(settings, sequence=sequence)
    ranked = GnnRansacMethod().run(data)
    assert ranked.keys() == plain.keys()
    np.testing.assert_array_equal(ranked.verified, plain.verified)
    np.testing.assert_array_equal(ranked.accepted, plain.accepted)
    np.testing.assert_array_equal(ranked.score[plain.verified], plain.score[plain.verified])
    expected = plain.score.copy()
    strong = {}  # query -> [(match, rank)] of the loops RANSAC confirmed at the guide's inlier ratio
    for i in np.flatnonzero(plain.verified):
        q, m = int(plain.query[i]), int(plain.match[i])
        outcome = data.verify("xfeat", q, m)
        strong_loop = outcome.inlier_ratio >= sequence.min_inlier_ratio
        if outcome.accepted and outcome.T_query_match is not None and strong_loop:
            strong.setdefault(q, []).append((m, float(plain.score[i])))
    for i in np.flatnonzero(~plain.verified):
        q, m = int(plain.query[i]), int(plain.match[i])
        near = [r - step * abs(m - c) for c, r in strong.get(q, []) if 1 <= abs(m - c) <= width]
        expected[i] = max([expected[i], *near])
    np.testing.assert_allclose(ranked.score, expected, atol=1e-6)
    assert (ranked.score > plain.score + 1e-9).any(), "no unverified pair sat next to a strong loop"
    assert np.all(ranked.score[~plain.verified] < 2.0)  # below the loop they sit next to
    data.settings = settings


def _run_cli(args):
    from loopgnn_ros.cli import main

    return main(["evaluate", *map(str, args)])


def _check_json(path, sequences, methods):
    data = json.loads(path.read_text())
    assert set(data) >= {"sequences", "mean"}
    assert set(data["sequences"]) == set(sequences)
    for name in sequences:
        assert set(data["sequences"][name]) == set(methods)
        for row in data["sequences"][name].values():
            _check_metrics(row)
    assert set(data["mean"]) == set(methods)
    return data


@pytest.mark.slow
def test_cli_on_image_folder_with_loop_matrix(sequence, tmp_path, capsys):
    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(len(sequence)):
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(sequence.image(i), cv2.COLOR_RGB2BGR))
    np.save(tmp_path / "loops.npy", sequence_labels(sequence))
    out = tmp_path / "result.json"
    code = _run_cli(
        [
            folder,
            "--loop-gt",
            tmp_path / "loops.npy",
            "--methods",
            "vlad,xfeat-ransac",
            "--extractor",
            "orb",
            "--max-keypoints",
            300,
            "--vocabulary",
            VOCABULARY["path"],
            "--retrieval-ratio",
            0.1,
            "--min-neighbours",
            3,
            "--neighbours",
            10,
            "--exclude-recent",
            4,
            "--protocol",
            "paper",
            "--json",
            out,
            "--plots",
            tmp_path / "plots",
            "--no-progress",
        ]
    )
    assert code == 0
    data = _check_json(out, ["images"], ["vlad", "xfeat-ransac"])
    ransac = data["sequences"]["images"]["xfeat-ransac"]
    assert ransac["pairs_verified"] > 0
    assert ransac["rpe_deg"] is None and ransac["ate"] is None  # no poses in an image folder
    assert data["sequences"]["images"]["vlad"]["ap"] > 0.3
    assert (tmp_path / "plots" / "pr_images.png").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "AP [%]" in printed and "xfeat-ransac" in printed


def test_cli_rejects_unknown_method(tmp_path, capsys):
    assert _run_cli([tmp_path, "--methods", "vlad,nonsense"]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert _run_cli([tmp_path, "--weights-dir", tmp_path / "missing"]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert _run_cli([tmp_path, "--sequence-depth", "-1"]) == 2
    assert "depth and width must be >= 0" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_on_synthetic_td2_bag(tmp_path):
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag
    from loopgnn_ros.data.synth.generator import make_sequence

    bag = tmp_path / "synth.bag"
    write_synth_bag(make_sequence("td2", seed=3, n_frames=40, split="test"), bag, progress=False)
    out = tmp_path / "result.json"
    args = [
        bag,
        "--methods",
        "vlad,bow,xfeat-ransac",
        "--extractor",
        "orb",
        "--max-keypoints",
        200,
        "--exclude-recent",
        3,
        "--json",
        out,
        "--cache",
        tmp_path / "cache",
        "--no-progress",
    ]
    assert _run_cli(args) == 0
    data = _check_json(out, ["synth"], ["vlad", "bow", "xfeat-ransac"])
    rows = data["sequences"]["synth"]
    assert rows["xfeat-ransac"]["pairs_verified"] == rows["xfeat-ransac"]["pairs_scored"] > 0
    assert rows["vlad"]["pairs_scored"] == rows["xfeat-ransac"]["pairs_scored"]
    # features went into the keyframe cache entry and a second run reuses them
    assert list((tmp_path / "cache").rglob("features_orb_200_*.npz"))


def test_vlad_is_fooled_by_aliasing(sequence):
    from loopgnn_ros.core.metrics import precision_at_top

    aliased = make_loop_sequence(alias=True)
    settings = _settings("paper", vocabulary=VOCABULARY.get("path"))
    run = evaluate_sequence(aliased, [create_method("vlad")], settings).runs["vlad"]
    labels = run.labels
    # the aliased place pairs (half a lap apart, facing away) are retrieved, are not loops ...
    q, m = run.pairs.query, run.pairs.match
    alias_pairs = ~labels & (np.abs((q % 24) - (m % 24)) == 12)
    assert alias_pairs.sum() >= 3
    # ... and VLAD ranks them among its best: precision of its top 10 % is below 1
    assert precision_at_top(labels, run.pairs.score, 0.10) < 1.0
    assert run.pairs.score[alias_pairs].mean() > np.median(run.pairs.score[labels])


@pytest.mark.slow
def test_efficiency_curve_and_experiment_rows(sequence, checkpoints, feature_cache, monkeypatch, tmp_path):
    import torch

    from loopgnn_ros.core import verify as verify_module
    from loopgnn_ros.learn.experiments import TOP_N_ONLY, efficiency_curve, experiment_methods

    torch.set_num_threads(1)
    settings = _settings(
        "paper",
        extractor="xfeat",
        vocabulary=None,
        checkpoints=checkpoints,
        cache_dir=feature_cache,
        rule=LoopRule(verified_score="inlier-ratio"),  # the paper's score: all verified = xfeat-ransac
    )
    result = evaluate_sequence(sequence, experiment_methods("efficiency"), settings, keep_data=True)
    calls = []
    monkeypatch.setattr(verify_module, "verify_pair", lambda *a, **k: calls.append(a) or None)
    curve = efficiency_curve(result.data, points=5)
    # the curve and its reference reuse the rows' verifications instead of verifying again
    assert calls == []
    assert create_method("xfeat-ransac").run(result.data) is result.runs["xfeat-ransac"].pairs
    # the paper's top-N curve verifies exactly N; the guided one at least N (default settings guide)
    plain = [p["pairs_verified"] for p in curve[TOP_N_ONLY]]
    guided = [p["pairs_verified"] for p in curve["loopgnn-ransac"]]
    assert plain == sorted(plain) and plain[0] == 10
    assert [p["top_n"] for p in curve[TOP_N_ONLY]] == plain
    assert all(g >= n for g, n in zip(guided, plain, strict=True))
    # verifying every pair in GNN order ends where verify-all does
    for points in (curve[TOP_N_ONLY], curve["loopgnn-ransac"]):
        assert points[-1]["pairs_verified"] == curve["xfeat-ransac"]["pairs_verified"]
        assert points[-1]["ap"] == pytest.approx(curve["xfeat-ransac"]["ap"])
    # the extractor ablation names its rows per extractor and skips those without a checkpoint
    rows_of = {m.name: m for m in experiment_methods("extractor")}
    assert list(rows_of)[:3] == ["vlad[xfeat]", "pair-netvlad[xfeat]", "loopgnn[xfeat]"]
    ablation = [rows_of[f"{m}[{e}]"] for e in ("xfeat", "orb") for m in ("pair-netvlad", "loopgnn")]
    extractor_rows = evaluate_sequence(sequence, ablation, settings)
    assert set(extractor_rows.runs) == {"pair-netvlad[xfeat]", "loopgnn[xfeat]"}
    assert "no pair-netvlad checkpoint for orb" in extractor_rows.skipped["pair-netvlad[orb]"]
    # --weights-dir supplies an ORB vocabulary and checkpoint (packed bits unpacked to 256-D)
    from loopgnn_ros.core.model.checkpoint import save_checkpoint
    from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig

    weights = tmp_path / "weights"
    weights.mkdir()
    shutil.copy(VOCABULARY["path"], weights / "vlad_orb.npz")
    orb_model = ModelConfig(descriptor_dim=256, n_clusters=8, node_dim=32, edge_dim=8, depth=1, heads=2)
    save_checkpoint(weights / "loopgnn_orb.pt", LoopGNN(orb_model).eval(), extractor="orb")
    local = dataclasses.replace(settings, weights_dir=weights)
    rows = evaluate_sequence(
        sequence, [rows_of[f"{m}[orb]"] for m in ("vlad", "pair-netvlad", "loopgnn")], local
    )
    assert set(rows.runs) == {"vlad[orb]", "loopgnn[orb]"} and set(rows.skipped) == {"pair-netvlad[orb]"}
    assert rows.runs["vlad[orb]"].pairs.keys() == rows.runs["loopgnn[orb]"].pairs.keys()
    _check_metrics(rows.runs["loopgnn[orb]"].metrics)


def test_neighbourhood_rows_scale_the_clique_floor_with_the_ratio():
    from types import SimpleNamespace

    from loopgnn_ros.learn.experiments import NEIGHBOURHOOD_RATIOS, experiment_methods
    from loopgnn_ros.learn.methods.gnn import GnnMethod

    base = RetrievalConfig(retrieval_ratio=0.01, min_neighbours=20, max_neighbours=100, exclude_recent=20)
    data = SimpleNamespace(settings=SimpleNamespace(retrieval=base))
    rows = experiment_methods("neighbourhood")
    configs = [row._retrieval(data) for row in rows]  # type: ignore[attr-defined]
    assert [c.retrieval_ratio for c in configs] == list(NEIGHBOURHOOD_RATIOS)
    assert [c.min_neighbours for c in configs] == [10, 20, 30]
    assert all(c.max_neighbours == 100 and c.exclude_recent == 20 for c in configs)
    # no override: the settings as given; a floor never exceeds the cap
    assert GnnMethod()._retrieval(data) is base
    capped = SimpleNamespace(settings=SimpleNamespace(retrieval=RetrievalConfig(0.01, 80, 100, 20)))
    assert GnnMethod(retrieval_ratio=0.015)._retrieval(capped).min_neighbours == 100


@pytest.mark.parametrize("protocol", ["online", "paper"])
def test_verification_outcomes_are_cached_on_disk(sequence, tmp_path, monkeypatch, protocol):
    import loopgnn_ros.core.verify as verify_module

    settings = _settings(protocol, cache_dir=tmp_path)
    first = evaluate_sequence(sequence, [create_method("xfeat-ransac")], settings).runs["xfeat-ransac"]
    files = sorted(tmp_path.rglob("verify_orb_*.npz"))
    assert len(files) == 1
    with np.load(files[0]) as stored:
        assert stored["pairs"].shape == (first.metrics["pairs_verified"], 2)

    def refuse(*args, **kwargs):
        raise AssertionError("a cached pair was verified again")

    # a second run verifies nothing: every outcome comes from the file, and the row is identical
    monkeypatch.setattr(verify_module, "verify_pair", refuse)
    again = evaluate_sequence(sequence, [create_method("xfeat-ransac")], settings).runs["xfeat-ransac"]
    assert again.pairs.keys() == first.pairs.keys()
    np.testing.assert_array_equal(again.pairs.score, first.pairs.score)
    assert first.pairs.accepted is not None and again.pairs.accepted is not None
    np.testing.assert_array_equal(again.pairs.accepted, first.pairs.accepted)
    assert again.metrics == {**first.metrics, "seconds": again.metrics["seconds"]}
    # another verification setting never reads those outcomes
    stricter = dataclasses.replace(
        settings, verification=dataclasses.replace(settings.verification, min_inlier_ratio=0.9)
    )
    with pytest.raises(AssertionError, match="verified again"):
        evaluate_sequence(sequence, [create_method("xfeat-ransac")], stricter)


@pytest.mark.parametrize("protocol", ["online", "paper"])
def test_adapt_vocabulary_rows_use_the_scene_vocabulary(sequence, protocol, monkeypatch):
    """--adapt-vocabulary N: the pairs of later queries are scored with a vocabulary fitted on the scene."""
    from loopgnn_ros.core.detector import LoopDetector
    from loopgnn_ros.core.vlad import vocabulary_sha
    from loopgnn_ros.core.vocabulary_adaptation import VocabularyConfig, fit_like

    n = len(sequence)
    half = n // 2
    detectors = []
    init = LoopDetector.__init__

    def spy(self, *args, **kwargs):
        init(self, *args, **kwargs)
        detectors.append(self)

    monkeypatch.setattr(LoopDetector, "__init__", spy)
    settings = _settings(protocol, adapt_vocabulary=half)
    data = SequenceData(sequence, settings, sequence_labels(sequence))
    pairs = create_method("vlad").run(data)
    base = VladVocabulary.load(VOCABULARY["path"])
    feats = data.features("orb")
    expected = fit_like([f.descriptors for f in feats[:half:2]], base, VocabularyConfig(adapt_after=half))
    if protocol == "online":
        (detector,) = detectors
        assert detector.vocabulary_state == "adapted"
        used = detector.vocabulary
    else:
        assert not detectors
        used = data.vocabulary("orb")
    assert vocabulary_sha(used) == vocabulary_sha(expected) != vocabulary_sha(base)
    # a later query's pairs are scored by the cosine of the scene vocabulary's VLAD rows
    late = np.flatnonzero(pairs.query >= half)
    assert late.size
    for k in late[:10]:
        q, m = int(pairs.query[k]), int(pairs.match[k])
        rows = used.encode_batch([feats[q].descriptors, feats[m].descriptors])
        assert pairs.score[k] == pytest.approx(float(rows[0] @ rows[1]), abs=1e-3)
    with pytest.raises(ValueError, match="adapt-vocabulary"):
        _settings(protocol, adapt_vocabulary=-1)

"""The ``xfeat-ransac`` baseline: verify every VLAD-retrieved pair; score = inlier ratio (0 if rejected)."""

from __future__ import annotations

import time

from loopgnn_ros.learn.methods.runners import node_accepts, run_detector, verified_score
from loopgnn_ros.learn.methods.scores import PairScores
from loopgnn_ros.learn.methods.sequence_data import SequenceData

__all__ = ["XFeatRansacMethod"]


class XFeatRansacMethod:
    """Mutual matching + fundamental-matrix RANSAC on every retrieved pair (``--extractor`` features)."""

    name = "xfeat-ransac"
    verifies = True

    def run(self, data: SequenceData) -> PairScores:
        """Verify and score the retrieved pairs of one sequence (memoised: experiments reuse the run)."""
        key = ("xfeat-ransac", data.settings.extractor, data.settings.retrieval)
        if key not in data.memo:
            data.memo[key] = self._run(data)
        pairs: PairScores = data.memo[key]
        return pairs

    def _run(self, data: SequenceData) -> PairScores:
        from loopgnn_ros.core.scoring import VerifyAllScorer

        ext = data.settings.extractor
        if data.settings.protocol == "online":
            return run_detector(data, VerifyAllScorer(), extractor=ext, mode="verify-all", desc=self.name)
        neighbourhoods = data.vlad_neighbourhoods(ext)
        tic = time.perf_counter()
        keys = sorted(
            {(max(q, int(c)), min(q, int(c))) for q, cands in enumerate(neighbourhoods) for c in cands}
        )
        rule = data.settings.rule
        records, verified, poses, accepted = [], {}, {}, {}
        chunks = [keys[i : i + 64] for i in range(0, len(keys), 64)]
        for chunk in data.progress(chunks, self.name):
            for (q, m), outcome in zip(chunk, data.verify_many(ext, chunk), strict=True):
                records.append((q, m, verified_score(outcome)))
                verified[(q, m)] = True
                accepted[(q, m)] = node_accepts(rule, 1.0, outcome)  # the scorer scores every pair 1
                if outcome.T_query_match is not None:
                    poses[(q, m)] = outcome.T_query_match
        pairs = PairScores.from_records(records, verified=verified, poses=poses, accepted=accepted)
        pairs.seconds = time.perf_counter() - tic
        return pairs

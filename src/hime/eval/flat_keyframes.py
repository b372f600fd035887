"""The MemER-like keyframe filter of the `flat_memory` baseline.

The flat baseline asks the Planner, at every periodic call, to nominate keyframes among its recent
frames. Nominations pile up, and neighbouring frames of one event get nominated again and again,
so MemER (Sridhar et al., 2025) and the HiMe prototype's `flat_memory/app.py` reduce them the same
way: 1D single-linkage clustering of the nominated frame indices with a merge distance `d` (5),
one representative per cluster (the median), and only the last `max_keyframes` (8) are kept: a
FIFO that forgets the early frames, which is the weakness the paper measures.
"""

from __future__ import annotations

MERGE_DISTANCE = 5
MAX_KEYFRAMES = 8


def cluster_keyframes(
    nominations: list[int], merge_distance: int = MERGE_DISTANCE, max_keyframes: int = MAX_KEYFRAMES
) -> list[int]:
    """Keyframe indices (ascending, at most `max_keyframes`) from every nomination so far.

    `nominations` are episode-wide frame indices (the runtime passes control steps, one frame a
    step; never the 1-based position inside one request, which would merge unrelated frames of
    different calls), repeats allowed: a frame nominated twice weighs twice in its cluster's median.
    Single linkage in 1D means: sort, and start a new cluster wherever the gap to the previous
    nomination exceeds `merge_distance`. The representative is the lower median so that it is
    always a frame that was actually nominated (an average of two indices may name a frame the
    model never saw as important).
    """
    if merge_distance < 0:
        raise ValueError(f"merge_distance must be >= 0, got {merge_distance}")
    if max_keyframes < 1:
        raise ValueError(f"max_keyframes must be >= 1, got {max_keyframes}")
    if any(n < 0 for n in nominations):
        raise ValueError(f"frame indices must be >= 0, got {sorted(nominations)[0]}")
    ordered = sorted(nominations)
    clusters: list[list[int]] = []
    for index in ordered:
        if clusters and index - clusters[-1][-1] <= merge_distance:
            clusters[-1].append(index)
        else:
            clusters.append([index])
    representatives = [c[(len(c) - 1) // 2] for c in clusters]
    return representatives[-max_keyframes:]

"""The knobs of the query path and their defaults (chosen on the CMU benchmark: docs/method.md)."""
from __future__ import annotations

from dataclasses import dataclass

from smofinder.core.constants import DTW_KINDS


RESCORED = 30  # first-stage passages the second stage scores again past the shortlist, per 10 results (bench/query_path.py)


@dataclass(frozen=True)
class QuerySettings:
    """Knobs of the query path (defaults in :data:`DEFAULTS`)."""

    k: int = 10
    epsilon: float = 0.4
    n_candidates: int = 600
    max_stretch: float = 2.0
    step: int = 6  # first-stage samples: every 6th frame at 120 fps (20 Hz; 4 measured no better: docs/method.md)
    dtw: str = "exact"
    band: float = 0.25
    fastdtw_radius: int = 1
    jobs: int = 2
    per_motion: int | None = None  # at most this many passages of one motion (None: no cap)
    refine: bool = True  # the second stage (smofinder.query.refine) after exact open-end DTW
    warp_penalty: float | None = None  # DTW's per horizontal or vertical step (None: the feature's WARP_PENALTIES)

    @property
    def shortlist(self) -> int:
        """Passages of the first stage that the second scores again: ``k`` + 5, and a fifth more for large ``k``."""
        return self.k + max(5, self.k // 5)

    @property
    def rescored(self) -> int:
        """Passages of the first stage that the second scores again: the :attr:`shortlist`
        first, and as many more against the cost of its last (``RESCORED`` per 10 results)."""
        return self.shortlist + RESCORED * max(10, self.k) // 10

    @property
    def anchors(self) -> int:
        """Landmarks kept near ``q_1`` and near ``q_m``: ``n_candidates`` per 10
        results asked, never fewer than ``n_candidates``."""
        return self.n_candidates * max(10, self.k) // 10

    def __post_init__(self):
        if self.k < 1:
            raise ValueError(f"k must be at least 1, got {self.k}")
        if self.epsilon < 0:
            raise ValueError(f"epsilon must be >= 0, got {self.epsilon}")
        if self.n_candidates < 1:
            raise ValueError(f"n_candidates must be at least 1, got {self.n_candidates}")
        if self.dtw not in DTW_KINDS:
            raise ValueError(f"dtw must be one of {', '.join(DTW_KINDS)}, got {self.dtw!r}")
        if self.per_motion is not None and self.per_motion < 1:
            raise ValueError(f"per_motion must be at least 1, got {self.per_motion}")
        if self.warp_penalty is not None and not self.warp_penalty >= 0:
            raise ValueError(f"warp_penalty must be >= 0, got {self.warp_penalty}")
        if self.step < 1 or self.max_stretch < 1:
            raise ValueError("step must be >= 1 and max_stretch >= 1")


DEFAULTS = QuerySettings()

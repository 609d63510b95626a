"""LED tracking (Section III): transition intervals, the SMP and general particle filters, step synchronisation."""
from evgrasp.tracking.evidence import evidence_matrix, triangle_pdf
from evgrasp.tracking.filters import TrackerParams, TrackResult, run_tracker, track
from evgrasp.tracking.intervals import INTERVAL_DTYPE, transition_intervals

__all__ = [
    "INTERVAL_DTYPE", "transition_intervals", "triangle_pdf", "evidence_matrix",
    "TrackerParams", "TrackResult", "track", "run_tracker",
]

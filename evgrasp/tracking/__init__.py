"""LED tracking (Section III): transition intervals, the SMP and general particle filters, step synchronisation."""
from evgrasp.tracking.intervals import INTERVAL_DTYPE, transition_intervals

__all__ = ["INTERVAL_DTYPE", "transition_intervals"]

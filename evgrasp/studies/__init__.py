"""Studies that reproduce the paper's sensor and tracking figures in the twin."""

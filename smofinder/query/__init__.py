"""The query path: anchors from the M-trees, DTW scoring, the choice of results; and the exact reference."""

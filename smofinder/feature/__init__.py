"""Per-frame features, their weights and the one frame distance, and the segmentation into landmarks."""

"""Self-supervised training data (poles tracked across the scans of a pass), losses and the trainer."""

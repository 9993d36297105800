"""Evaluation: distances and topology of skeletons, the exact 2D medial-axis reference, seeded degradations."""
